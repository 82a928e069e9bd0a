"""Small scenes shared by several test folders."""


def tiny_coarsening(name: str = "tiny scene", n: int = 60, n_below: int = 40) -> dict:
    """Prepared by the paper's protocol and coarsened briefly: a second or two of work."""
    return {
        "name": name, "seed": 3, "dim": 2, "n": n, "phi": 0.9,
        "physics": {"epsilon": 0.05},
        "stages": [
            {"effects": ["elastic", "compress"], "compress": {"phi_start": 0.45, "rate": 1.0}},
            {"effects": ["elastic"], "until": {"relaxed": {"rtol": 1e-6, "window": 100}}},
            {"effects": ["elastic", "gas_film"], "until": {"n_below": n_below, "t_star": 100}},
        ],
        "output": {"series_dt_star": 0.1, "snapshots": 0},
    }
