"""Pinhole cameras of the TUM RGB-D benchmark (Freiburg 1/2/3 Kinects)."""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from advslam.errors import DataError

#: Depth PNGs store 5000 units per metre in every TUM sequence.
TUM_DEPTH_FACTOR = 5000.0


@dataclass(frozen=True)
class Camera:
    """Intrinsics, radial-tangential distortion (OpenCV order k1 k2 p1 p2 k3) and the rolling shutter's
    readout time (``readout_s``: seconds from the first image row's exposure to the last's, top to bottom;
    0 for a global shutter), which :mod:`advslam.slam.shutter` compensates."""

    name: str
    fx: float
    fy: float
    cx: float
    cy: float
    width: int = 640
    height: int = 480
    dist: tuple[float, float, float, float, float] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))
    depth_factor: float = TUM_DEPTH_FACTOR
    readout_s: float = 0.0

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the conventional name
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> np.ndarray:
        return np.asarray(self.dist, dtype=np.float64)

    def to_dict(self) -> dict:
        return {"name": self.name, "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                "width": self.width, "height": self.height, "dist": list(self.dist),
                "depth_factor": self.depth_factor, **({"readout_s": self.readout_s} if self.readout_s else {})}

    @classmethod
    def from_dict(cls, d: dict, source: str = "camera") -> "Camera":
        """A camera from its fields (a sequence's ``camera.json``); ``source`` names it in errors."""
        import dataclasses

        if not isinstance(d, dict):
            raise DataError(f"{source}: expected a JSON object of camera fields, got {type(d).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        missing = sorted({"name", "fx", "fy", "cx", "cy"} - set(d))
        unknown = sorted(set(d) - known)
        problems = ([f"missing field(s) {missing}"] if missing else []) + \
            ([f"unknown field(s) {unknown}"] if unknown else [])
        if problems:
            raise DataError(f"{source}: {'; '.join(problems)}; a camera has {sorted(known)}")
        d = dict(d)
        d["dist"] = tuple(d.get("dist", (0.0,) * 5))
        return cls(**d)


#: Rolling-shutter readout of the Microsoft Kinect's colour camera (fr1, fr2), which TUM does not publish:
#: 30 ms, the order of a 30 Hz CMOS sensor's frame period (Kerl et al., ICCV 2015, simulate 28 ms for such
#: RGB-D cameras). ``benchmarks/rolling_shutter.py`` shows it on the fr1 heads with the groundtruth's rate.
KINECT_READOUT_S = 0.030

# Calibrations published on the TUM RGB-D "file formats" page (RGB camera of each Kinect). fr3's Asus Xtion has
# no known readout, so it (and the ROS default) is taken as a global shutter.
CAMERAS: dict[str, Camera] = {
    "freiburg1": Camera("freiburg1", 517.3, 516.5, 318.6, 255.3,
                        dist=(0.2624, -0.9531, -0.0054, 0.0026, 1.1633), readout_s=KINECT_READOUT_S),
    "freiburg2": Camera("freiburg2", 520.9, 521.0, 325.1, 249.7,
                        dist=(0.2312, -0.7849, -0.0033, -0.0001, 0.9172), readout_s=KINECT_READOUT_S),
    "freiburg3": Camera("freiburg3", 535.4, 539.2, 320.1, 247.6),
    # The ROS default calibration, which TUM recommends when no other is known.
    "default": Camera("default", 525.0, 525.0, 319.5, 239.5),
}

_FREIBURG_RE = re.compile(r"freiburg([123])|fr([123])[_\-]")


def camera_for(name_or_dir: str) -> Camera:
    """The camera named ``freiburg1|2|3|default``, or the one a TUM directory name implies."""
    if name_or_dir in CAMERAS:
        return CAMERAS[name_or_dir]
    m = _FREIBURG_RE.search(str(name_or_dir).lower())
    if m:
        return CAMERAS["freiburg" + (m.group(1) or m.group(2))]
    raise DataError(
        f"cannot tell the camera from {name_or_dir!r}: name one of {sorted(CAMERAS)} explicitly "
        "(or write camera.json into the sequence directory)")
