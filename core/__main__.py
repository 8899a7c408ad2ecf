"""``python -m core``: see ``core.cli``.

BLAS runs on one thread unless the environment says otherwise: the solver's
matrices are small, and a second OpenBLAS thread made the polish 1.6–5× slower
(issue 10's measurement: 133–449 ms against 77–85 ms). It must be set before
numpy is imported.
"""

import os
import sys

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from .cli import main

sys.exit(main())
