"""The README's three-line REST example works against a running lab, line by line."""

from __future__ import annotations

import csv
import io
import re
from pathlib import Path

from tests.support.lab import wait_done

README = Path(__file__).resolve().parents[3] / "README.md"


def curl_lines() -> list[str]:
    block = next(b for b in re.findall(r"```bash\n(.*?)```", README.read_text(), flags=re.S)
                 if "curl" in b and "/api/jobs" in b)
    return [ln for ln in block.splitlines() if ln.startswith("curl ")]


def test_readme_rest_example(lab, http):
    lines = curl_lines()
    assert len(lines) == 3
    answers, job_id = [], None
    for ln in lines:
        method = "POST" if "-X POST" in ln else "GET"
        url = re.search(r"'?(http://127\.0\.0\.1:8000\S*?)'?(\s|$)", ln).group(1)
        path = url.removeprefix("http://127.0.0.1:8000")
        if job_id is not None:
            path = path.replace("ID", job_id)
            wait_done(http, job_id)  # a script would poll the second line until "completed"
        r = lab.api(method, path)
        assert r.status_code < 300, (ln, r.text)
        answers.append(r)
        job_id = job_id or r.json()["id"]
    assert answers[1].json()["id"] == job_id
    rows = list(csv.DictReader(io.StringIO(answers[2].text)))
    assert rows and "N" in rows[0] and "t_star" in rows[0]
