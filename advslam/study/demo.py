"""The offline demo: the synthetic sequence, clean vs FGSM vs the random-sign control, end to end."""

from __future__ import annotations

import logging
from pathlib import Path

from advslam.errors import AdvslamError

logger = logging.getLogger(__name__)


def run_demo(frames: int = 120, out: str | Path = "reports/demo", eps: float = 0.05,
             progress: bool = True) -> dict:
    """Execute ``notebooks/00_quickstart`` as a batch job (baseline, FGSM from the real MobileNetV2 and the
    random-sign control on the synthetic sequence) and print the numbers it glued. The executed notebook is
    ``out/notebooks/00_quickstart.ipynb``, its runs and figures ``out/runs`` and ``out/figures``."""
    import scrapbook as sb

    from advslam.batch.runner import Job, run_jobs
    from advslam.core.provenance import sha256_file, sha256_json

    from advslam.core.paths import CHECKOUT, NOTEBOOKS

    root = CHECKOUT
    notebook = NOTEBOOKS / "00_quickstart.ipynb"
    out = Path(out).resolve()
    params = {"sequence": "synthetic", "frames": frames, "eps": eps, "runs_dir": str(out / "runs"),
              "figures_dir": str(out / "figures")}
    # The key as advslam batch computes it, so the executed notebook reads as finished to a batch too.
    job = Job("00_quickstart", notebook, params, sha256_json({"notebook": sha256_file(notebook),
                                                              "parameters": params}))
    (res,) = run_jobs([job], out, workers=0, cwd=root, force=True, progress=progress)
    if res.status == "failed":
        last = (res.error or "").strip().splitlines()[-1:] or ["unknown error"]
        raise AdvslamError(f"the demo notebook failed: {last[0]} (executed copy: {res.output})")
    scraps = {k: v.data for k, v in sb.read_notebook(res.output).scraps.items()
              if not isinstance(v.data, (list, dict))}
    width = max(map(len, scraps), default=0)
    for k, v in scraps.items():
        print(f"{k:{width}s}  {v:.4f}" if isinstance(v, float) else f"{k:{width}s}  {v}")
    print(f"executed notebook: {res.output}\nfigures: {out / 'figures'}")
    return scraps
