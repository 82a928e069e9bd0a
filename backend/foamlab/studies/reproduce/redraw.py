"""``python -m foamlab.studies.reproduce.redraw [--jamming] DATA_DIR --out OUT_DIR
[--png-prefix P]``: redraw the figures of ``foamlab reproduce`` from their data files alone
(:func:`foamlab.studies.reproduce.figures.main`)."""

import sys

from .figures import main

if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
