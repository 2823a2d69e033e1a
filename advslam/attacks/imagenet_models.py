"""The real pretrained ImageNet classifiers the project knows by name, and where each file comes from.

Coral's int8 TFLite MobileNets (github.com/google-coral/test_data, Apache-2.0): the offline surrogates. A
file is taken from the shared assets (``ADVSLAM_SHARED``) when they hold it, else from the cache, else
downloaded and checked against its sha256. Free of torch, so CLI help and error messages can name them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from advslam.core.paths import shared_dir

_CORAL = "https://github.com/google-coral/test_data/raw/master/"


@dataclass(frozen=True)
class ImagenetModel:
    """One known TFLite classifier: ``shared/<relpath>`` offline, ``url`` online, pinned by ``sha256``."""

    relpath: str
    url: str
    sha256: str
    description: str

    @property
    def name(self) -> str:
        """The file's stem, the name ``tflite:NAME`` accepts."""
        return Path(self.relpath).stem


_KNOWN = (
    ImagenetModel("models/imagenet/mobilenet_v2_1.0_224_quant.tflite", _CORAL + "mobilenet_v2_1.0_224_quant.tflite",
                  "7aad0c74c5e3c06e5eb3c827e13304fdd68a83da6087d92ee169c24ff9fd4776",
                  "MobileNetV2 1.0, 224x224 (the study's surrogate)"),
    ImagenetModel("models/imagenet/mobilenet_v1_0.75_192_quant.tflite",
                  _CORAL + "mobilenet_v1_0.75_192_quant.tflite",
                  "41daeb22fdcf947e0e5ec32373aa9df7c31f3ef45dbd0ef7b5940fbce3c20f6a",
                  "MobileNetV1 0.75, 192x192"),
)
#: Known classifiers by name (file stem), in the order CLI help lists them; the first is the default.
IMAGENET_MODELS: dict[str, ImagenetModel] = {m.name: m for m in _KNOWN}
DEFAULT_MODEL = _KNOWN[0].name


def known_model_name(arg: str) -> str | None:
    """The known model ``arg`` names (``NAME`` or ``NAME.tflite``, no directory), or None."""
    stem = arg[:-len(".tflite")] if arg.endswith(".tflite") else arg
    return stem if stem in IMAGENET_MODELS and "/" not in arg else None


def model_file(name: str) -> Path:
    """The local file of known model ``name``: from the shared assets, else the cache, else downloaded
    (a DownloadError says what to do when offline)."""
    model = IMAGENET_MODELS[name]
    root = shared_dir()
    if root is not None and (root / model.relpath).is_file():
        return root / model.relpath
    from advslam.data.download import fetch
    from advslam.core.paths import cache_dir

    return fetch(model.url, cache_dir() / "models" / Path(model.relpath).name, model.sha256)
