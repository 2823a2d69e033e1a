"""The offline demo: the synthetic sequence, clean vs FGSM vs the random-sign control, end to end."""

from __future__ import annotations

import logging
from pathlib import Path

import pandas as pd

from advslam.paths import shared_dir

logger = logging.getLogger(__name__)

MOBILENET_V2_TFLITE = "models/imagenet/mobilenet_v2_1.0_224_quant.tflite"
MOBILENET_V2_URL = "https://github.com/google-coral/test_data/raw/master/mobilenet_v2_1.0_224_quant.tflite"
MOBILENET_V2_SHA256 = "7aad0c74c5e3c06e5eb3c827e13304fdd68a83da6087d92ee169c24ff9fd4776"


def default_surrogate() -> str:
    """The real pretrained MobileNetV2 (TFLite): from ADVSLAM_SHARED, else the cache, else downloaded."""
    root = shared_dir()
    if root is not None and (root / MOBILENET_V2_TFLITE).is_file():
        return f"tflite:{root / MOBILENET_V2_TFLITE}"
    from advslam.data.download import fetch
    from advslam.paths import cache_dir

    path = fetch(MOBILENET_V2_URL, cache_dir() / "models" / Path(MOBILENET_V2_TFLITE).name, MOBILENET_V2_SHA256)
    return f"tflite:{path}"


def run_demo(frames: int = 120, out: str | Path = "reports/demo", eps: float = 0.05,
             progress: bool = True) -> pd.DataFrame:
    """Baseline, FGSM (real MobileNetV2) and the noise control on the synthetic sequence; prints a table."""
    from advslam.data.synth import ensure_synthetic
    from advslam.experiment import AttackConfig, run_experiment

    seq = ensure_synthetic(frames=frames, seed=0)
    out = Path(out)
    surrogate = default_surrogate()
    runs = {
        "baseline": AttackConfig(),
        f"fgsm eps={eps:g}": AttackConfig(method="fgsm", surrogate=surrogate, eps=eps),
        f"noise eps={eps:g}": AttackConfig(method="noise", eps=eps, seed=0),
    }
    rows = []
    for name, attack in runs.items():
        res = run_experiment(seq, attack, out / attack.label, progress=progress)
        m, s = res.metrics, res.run["summary"]
        rows.append({"run": name, "ate_mean_origin_m": m["ate_mean_origin_m"],
                     "ate_rmse_se3_m": m["ate_rmse_se3_m"], "untracked_pct": m["untracked_pct"],
                     "median_inliers": s["median_inliers"], "fps": m.get("fps")})
    table = pd.DataFrame(rows).set_index("run")
    print(table.to_string(float_format=lambda v: f"{v:.4f}"))
    return table
