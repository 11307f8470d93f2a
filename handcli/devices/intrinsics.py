"""Camera calibration files: the pinhole + distortion model and its YAML forms.

:class:`Intrinsics` holds the camera matrix ``K`` (3, 3) in pixels, the OpenCV distortion
coefficients ``dist`` (N,) with N in {0, 4, 5, 8, 12, 14} (``k1 k2 p1 p2 [k3 ...]``), the
image size ``width`` x ``height`` in pixels and, when it came from ``calibrate camera``,
the RMS reprojection error ``rms_px`` in pixels.

Pixel convention: OpenCV's, the centre of the top-left pixel is (0, 0).

Accepted YAML forms (:func:`load_intrinsics`):

- ours (written by :meth:`Intrinsics.save`)::

      K: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
      dist: [k1, k2, p1, p2, k3]
      width: 640
      height: 480
      rms_px: 0.21

- the plain form of ``test_info.yaml``: ``K: [9 numbers]`` (row-major), ``width``,
  ``height``, no distortion, optionally nested under a group key. Choose a group with
  ``FILE#GROUP`` (or ``group=``); a file with a single group needs no choice.
- ROS ``camera_info`` YAML: ``camera_matrix: {rows, cols, data}``,
  ``distortion_coefficients: {data}``, ``image_width``, ``image_height``.

Validation errors are :class:`handcli.errors.IntrinsicsError` with one line naming the
file, the key, what was expected and what was found.

The module also reads and writes the camera-to-hand extrinsic written by
``calibrate extrinsics`` (:func:`save_camera_in_hand`, :func:`load_camera_in_hand`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from handcli.errors import InputError, IntrinsicsError
from handcli.files import atomic_write_text, check_regular_file
from handcli.model.se3 import pose_from_pq, pq_from_pose
from handcli.yaml_io import load_yaml, read_text

Array = NDArray[np.float64]

_K_KEYS = ("K", "camera_matrix")
_DIST_KEYS = ("dist", "distortion_coefficients", "D", "dist_coeffs")
_W_KEYS = ("width", "image_width")
_H_KEYS = ("height", "image_height")
_DIST_LENGTHS = (0, 4, 5, 8, 12, 14)


@dataclass
class Intrinsics:
    """Pinhole camera with OpenCV distortion.

    K: (3, 3) camera matrix in px; dist: (N,) OpenCV distortion coefficients (N = 0 means
    none); width, height: image size in px; rms_px: calibration RMS reprojection error in
    px (None when unknown).
    """

    K: Array
    dist: Array = field(default_factory=lambda: np.zeros(0))
    width: int = 640
    height: int = 480
    rms_px: float | None = None

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, dtype=float).reshape(3, 3)
        self.dist = np.asarray(self.dist, dtype=float).reshape(-1)
        self.width = int(self.width)
        self.height = int(self.height)

    @classmethod
    def from_fov(cls, width: int = 640, height: int = 480, hfov_deg: float = 60.0,
                 dist: Any = ()) -> Intrinsics:
        """A centred camera of horizontal field of view ``hfov_deg`` (square pixels)."""
        f = 0.5 * width / np.tan(np.radians(hfov_deg) / 2.0)
        K = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0, 0, 1]])
        return cls(K=K, dist=np.asarray(dist, float), width=width, height=height)

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def has_distortion(self) -> bool:
        return bool(self.dist.size and np.any(self.dist != 0.0))

    def to_dict(self) -> dict[str, Any]:
        """Our YAML form (plain lists and numbers)."""
        out: dict[str, Any] = {
            "K": [[float(v) for v in row] for row in self.K],
            "dist": [float(v) for v in self.dist],
            "width": self.width,
            "height": self.height,
        }
        if self.rms_px is not None:
            out["rms_px"] = float(self.rms_px)
        return out

    def save(self, path: str | Path, extra: dict[str, Any] | None = None) -> None:
        """Write our YAML form to ``path`` (``extra`` keys are added, e.g. provenance)."""

        data = self.to_dict()
        if extra:
            data.update(extra)
        text = ("# camera intrinsics (handcli); K in px, dist = OpenCV k1 k2 p1 p2 k3 ...,"
                " pixel centres at integers\n") + yaml.safe_dump(data, sort_keys=False)
        atomic_write_text(path, text)

    @classmethod
    def load(cls, path: str | Path, group: str | None = None) -> Intrinsics:
        """Same as :func:`load_intrinsics`."""
        return load_intrinsics(path, group)


def split_group(spec: str | Path) -> tuple[Path, str | None]:
    """``"file.yaml#group"`` -> (Path("file.yaml"), "group"); no suffix -> group None.

    A path that exists as given is never split.
    """
    s = str(spec)
    if "#" in s and not Path(s).exists():
        head, _, group = s.rpartition("#")
        return Path(head), group or None
    return Path(s), None


def load_intrinsics(path: str | Path, group: str | None = None) -> Intrinsics:
    """Read an intrinsics YAML in any accepted form (see the module docstring).

    ``path`` may carry a ``#GROUP`` suffix choosing a group; ``group`` overrides it.
    Raises IntrinsicsError naming file, key, expected and found.
    """

    file, suffix_group = split_group(path)
    group = group if group is not None else suffix_group
    check_regular_file(file, IntrinsicsError, f"intrinsics file {file}")
    if not file.is_file():
        raise IntrinsicsError(f"intrinsics file {file}: not found (expected a YAML file)")
    text = read_text(file, IntrinsicsError, "intrinsics")
    try:
        data = load_yaml(text)
    except (yaml.YAMLError, ValueError, RecursionError) as exc:  # incl. UnicodeDecodeError
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise IntrinsicsError(f"intrinsics file {file}: not valid YAML ({first})") from None
    if not isinstance(data, dict):
        raise IntrinsicsError(f"intrinsics file {file}: expected a mapping at the top level, "
                              f"found {type(data).__name__}")
    prefix = ""
    if group is not None:
        if group not in data or not isinstance(data[group], dict):
            groups = [k for k, v in data.items() if isinstance(v, dict)]
            raise IntrinsicsError(f"intrinsics file {file}: group '{group}' not found "
                                  f"(groups: {', '.join(map(str, groups)) or 'none'})")
        data, prefix = data[group], f"{group}."
    elif not any(k in data for k in _K_KEYS):
        groups = [k for k, v in data.items()
                  if isinstance(v, dict) and any(kk in v for kk in _K_KEYS)]
        if len(groups) == 1:
            data, prefix = data[groups[0]], f"{groups[0]}."
        elif len(groups) > 1:
            raise IntrinsicsError(f"intrinsics file {file}: several groups with a camera matrix "
                                  f"({', '.join(map(str, groups))}); choose one as "
                                  f"{file}#GROUP")
    return _parse(file, data, prefix)


def _find(data: dict[str, Any], keys: tuple[str, ...]) -> tuple[str, Any]:
    for k in keys:
        if k in data:
            return k, data[k]
    return keys[0], None


def _numbers(file: Path, key: str, value: Any, expected: str) -> Array:
    if isinstance(value, dict) and "data" in value:
        value = value["data"]
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an int beyond float
        raise IntrinsicsError(f"intrinsics file {file}: key {key}: expected {expected}, "
                              f"found {value!r}") from None
    if arr.dtype == object or not np.all(np.isfinite(arr)):
        raise IntrinsicsError(f"intrinsics file {file}: key {key}: expected {expected} "
                              f"(finite numbers), found {value!r}")
    return arr


def _parse(file: Path, data: dict[str, Any], prefix: str) -> Intrinsics:
    kkey, kval = _find(data, _K_KEYS)
    if kval is None:
        raise IntrinsicsError(f"intrinsics file {file}: key {prefix}K: expected a camera matrix "
                              f"(9 numbers or 3x3), found nothing (keys: "
                              f"{', '.join(map(str, data)) or 'none'})")
    K = _numbers(file, prefix + kkey, kval, "9 numbers or a 3x3 list")
    if K.size != 9:
        raise IntrinsicsError(f"intrinsics file {file}: key {prefix}{kkey}: expected 9 numbers "
                              f"or a 3x3 list, found {K.size} numbers")
    K = K.reshape(3, 3)
    if not (K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1])
            and K[1, 0] == 0 and K[2, 0] == 0):
        raise IntrinsicsError(f"intrinsics file {file}: key {prefix}{kkey}: expected "
                              f"[[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, "
                              f"found {K.tolist()}")
    dkey, dval = _find(data, _DIST_KEYS)
    dist = np.zeros(0)
    if dval is not None:
        dist = _numbers(file, prefix + dkey, dval, "a list of distortion coefficients").ravel()
        if dist.size not in _DIST_LENGTHS:
            raise IntrinsicsError(f"intrinsics file {file}: key {prefix}{dkey}: expected "
                                  f"0, 4, 5, 8, 12 or 14 coefficients, found {dist.size}")
    size = []
    for keys in (_W_KEYS, _H_KEYS):
        key, val = _find(data, keys)
        if val is None:
            raise IntrinsicsError(f"intrinsics file {file}: key {prefix}{key}: expected the "
                                  f"image size in px, found nothing")
        if isinstance(val, bool) or not isinstance(val, int | float) or val <= 0 \
                or (isinstance(val, float) and not np.isfinite(val)) or int(val) != val \
                or val > 1_000_000:
            raise IntrinsicsError(f"intrinsics file {file}: key {prefix}{key}: expected a "
                                  f"positive integer (px), found {val!r}")
        size.append(int(val))
    rms = data.get("rms_px", data.get("rms"))
    if rms is not None and (isinstance(rms, bool) or not isinstance(rms, int | float)):
        raise IntrinsicsError(f"intrinsics file {file}: key {prefix}rms_px: expected a number "
                              f"(px), found {rms!r}")
    return Intrinsics(K=K, dist=dist, width=size[0], height=size[1],
                      rms_px=None if rms is None else float(rms))


# --- camera-to-hand extrinsic ---------------------------------------------------------


def save_camera_in_hand(path: str | Path, camera_in_hand: Array,
                        extra: dict[str, Any] | None = None) -> None:
    """Write the pose camera_in_hand (4, 4) (x_hand = camera_in_hand @ x_camera) as YAML
    with keys ``camera_in_hand: {position: [m], quaternion_xyzw: [...], matrix: 4x4}``."""


    p, q = pq_from_pose(camera_in_hand)
    data: dict[str, Any] = {"camera_in_hand": {
        "position": [float(v) for v in p],
        "quaternion_xyzw": [float(v) for v in q],
        "matrix": [[float(v) for v in row] for row in np.asarray(camera_in_hand)],
    }}
    if extra:
        data.update(extra)
    text = ("# camera-to-hand extrinsic (handcli): x_hand = camera_in_hand @ x_camera, "
            "metres\n") + yaml.safe_dump(data, sort_keys=False)
    atomic_write_text(path, text)


def pose_from_mapping(source: str, data: Any, key: str) -> Array:
    """A pose (4, 4) from ``{position: [3], quaternion_xyzw: [4]}`` or ``{matrix: 4x4}``.

    ``source`` and ``key`` name the input in the InputError raised when it is malformed.
    """

    if not isinstance(data, dict):
        raise InputError(f"{source}: key {key}: expected a mapping with position and "
                         f"quaternion_xyzw, found {data!r}")
    if "matrix" in data:
        try:
            M = np.asarray(data["matrix"], dtype=float)
        except (TypeError, ValueError):
            M = np.zeros(0)
        if M.shape != (4, 4) or not np.allclose(M[3], [0, 0, 0, 1]) or \
                not np.allclose(M[:3, :3] @ M[:3, :3].T, np.eye(3), atol=1e-6):
            raise InputError(f"{source}: key {key}.matrix: expected a 4x4 rigid transform, "
                             f"found {data['matrix']!r}")
        return M
    try:
        p = np.asarray(data.get("position"), dtype=float)
        q = np.asarray(data.get("quaternion_xyzw"), dtype=float)
    except (TypeError, ValueError):
        p = q = np.zeros(0)
    if p.shape != (3,) or q.shape != (4,) or not np.all(np.isfinite(p)) \
            or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
        raise InputError(f"{source}: key {key}: expected position: [x, y, z] and "
                         f"quaternion_xyzw: [x, y, z, w] (non-zero), found {data!r}")
    return pose_from_pq(p, q)


def load_camera_in_hand(path: str | Path) -> Array:
    """Read the file written by :func:`save_camera_in_hand` -> camera_in_hand (4, 4)."""


    file = Path(path)
    check_regular_file(file, InputError, f"extrinsics file {file}")
    if not file.is_file():
        raise InputError(f"extrinsics file {file}: not found (expected a YAML file)")
    text = read_text(file, InputError, "extrinsics")
    try:
        data = load_yaml(text)
    except (yaml.YAMLError, ValueError, RecursionError):  # incl. UnicodeDecodeError
        raise InputError(f"extrinsics file {file}: not valid YAML") from None
    if not isinstance(data, dict) or "camera_in_hand" not in data:
        raise InputError(f"extrinsics file {file}: key camera_in_hand: expected a pose, "
                         f"found nothing")
    return pose_from_mapping(f"extrinsics file {file}", data["camera_in_hand"], "camera_in_hand")


# --- distortion -----------------------------------------------------------------------

_UNDISTORT_CRITERIA = (3, 40, 1e-10)  # cv2.TERM_CRITERIA_COUNT | EPS, 40 iterations, 1e-10


def undistort_pixels(points_px: Array, K: Array, dist: Array) -> Array:
    """Ideal pinhole pixels (N, 2) of distorted pixels (N, 2), both in OpenCV's convention.

    Iterates OpenCV's undistortion to convergence (its default is a fixed 5 iterations,
    visibly off toward the corners with strong distortion).
    """
    import cv2

    pts = np.asarray(points_px, dtype=np.float64).reshape(-1, 1, 2)
    K = np.asarray(K, dtype=np.float64)
    dist = np.asarray(dist, dtype=np.float64)
    if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4.x
        out = cv2.undistortPointsIter(pts, K, dist, None, K, _UNDISTORT_CRITERIA)
    else:  # OpenCV 5 takes the criteria in undistortPoints
        out = cv2.undistortPoints(pts, K, dist, R=None, P=K, criteria=_UNDISTORT_CRITERIA)
    return out.reshape(-1, 2)


# --- calibration from board views -----------------------------------------------------


@dataclass
class BoardSpec:
    """A calibration board.

    kind: "charuco" or "chessboard"; squares: (cols, rows) squares; square_size and
    marker_size (ChArUco only) in m; dictionary: OpenCV ArUco dictionary name.
    Board frame (OpenCV's): origin at the top-left corner of the board, x along the
    columns, y along the rows, z into the board.
    """

    kind: str
    squares: tuple[int, int]
    square_size: float
    marker_size: float = 0.0
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self) -> None:

        if self.kind not in ("charuco", "chessboard"):
            raise InputError(f"--board {self.kind}: expected charuco or chessboard")
        cols, rows = self.squares
        if cols < 3 or rows < 3:
            raise InputError(f"--squares {cols}x{rows}: expected at least 3x3 squares")
        if not 0 < self.square_size <= 1.0:
            raise InputError(f"--square-size {self.square_size}: expected metres, 0 < size <= 1")
        if self.kind == "charuco":
            if not 0 < self.marker_size < self.square_size:
                raise InputError(f"--marker-size {self.marker_size}: expected metres, "
                                 f"0 < marker size < square size ({self.square_size})")
            import cv2

            if not self.dictionary.startswith("DICT_") or not hasattr(cv2.aruco, self.dictionary):
                raise InputError(f"--dictionary {self.dictionary}: expected an OpenCV ArUco "
                                 f"dictionary name such as DICT_5X5_100 or DICT_4X4_50")
        elif cols == rows:
            raise InputError(f"--squares {cols}x{rows}: a square chessboard is ambiguous "
                             f"(rotated by 90 deg it looks the same); use unequal cols and rows")

    def cv_board(self):  # -> cv2.aruco.CharucoBoard
        """The cv2.aruco.CharucoBoard (ChArUco only)."""
        import cv2

        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(tuple(int(v) for v in self.squares),
                                      float(self.square_size), float(self.marker_size), d)

    def inner_corners(self) -> Array:
        """(N, 3) inner chessboard corners in the board frame, m, row-major from top-left."""
        cols, rows = self.squares
        j, i = np.mgrid[1:rows, 1:cols]
        return np.stack([i.ravel() * self.square_size, j.ravel() * self.square_size,
                         np.zeros(i.size)], -1)


def parse_squares(text: str) -> tuple[int, int]:
    """``"7x5"`` -> (7, 5); InputError otherwise."""

    parts = text.lower().replace("*", "x").split("x")
    try:
        cols, rows = (int(p) for p in parts)
    except ValueError:
        raise InputError(f"--squares {text}: expected COLSxROWS such as 7x5") from None
    return cols, rows


class BoardDetector:
    """Finds a board's corners in a frame -> (object points (n, 3), image points (n, 2))."""

    def __init__(self, spec: BoardSpec) -> None:
        import cv2

        self.spec = spec
        if spec.kind == "charuco":
            self.board = spec.cv_board()
            self._charuco = cv2.aruco.CharucoDetector(self.board)

    def detect(self, gray: NDArray[np.uint8], min_corners: int = 8
               ) -> tuple[Array, Array] | None:
        """Corners of the board seen in ``gray`` (H, W) uint8, or None when fewer than
        ``min_corners`` are found. Image points in OpenCV's pixel convention."""
        import cv2

        if self.spec.kind == "charuco":
            corners, ids, _, _ = self._charuco.detectBoard(gray)
            if ids is None or len(ids) < min_corners:
                return None
            obj = self.board.getChessboardCorners()[ids.ravel()]
            img = corners.reshape(-1, 2)
            # collinear corners (one row) cannot constrain a view
            centred = obj[:, :2] - obj[:, :2].mean(0)
            if np.linalg.svd(centred, compute_uv=False)[-1] < 1e-9:
                return None
            return obj.astype(np.float64), img.astype(np.float64)
        cols, rows = self.spec.squares
        pattern = (cols - 1, rows - 1)
        ok, corners = cv2.findChessboardCornersSB(gray, pattern, flags=cv2.CALIB_CB_ACCURACY)
        if not ok:
            ok, corners = cv2.findChessboardCorners(gray, pattern)
            if not ok:
                return None
            corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1),
                                       (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-4))
        return self.spec.inner_corners(), corners.reshape(-1, 2).astype(np.float64)


def calibrate_intrinsics(views: list[tuple[Array, Array]], width: int, height: int,
                         min_views: int = 5, source: str = "images") -> Intrinsics:
    """cv2.calibrateCamera over board views [(object (n, 3) m, image (n, 2) px)].

    Distortion model k1 k2 p1 p2 k3. Returns Intrinsics with rms_px. Raises
    InputError (one line) with too few views or when the solve fails.
    """
    import cv2


    if len(views) < min_views:
        raise InputError(f"{source}: {len(views)} usable board view(s), expected at "
                               f"least {min_views} (show the whole board, tilted, in "
                               f"different parts of the image)")
    obj = [np.asarray(o, np.float32).reshape(-1, 1, 3) for o, _ in views]
    img = [np.asarray(i, np.float32).reshape(-1, 1, 2) for _, i in views]
    try:
        rms, K, dist, _, _ = cv2.calibrateCamera(obj, img, (int(width), int(height)), None, None)
    except cv2.error as exc:
        raise InputError(f"{source}: calibration failed ({str(exc).strip().splitlines()[-1]}"
                               f"); use more varied views") from None
    K = np.asarray(K, float)
    if not (np.all(np.isfinite(K)) and K[0, 0] > 0 and K[1, 1] > 0 and np.isfinite(rms)):
        raise InputError(f"{source}: calibration gave no valid camera matrix; use more "
                               f"varied (tilted) views")
    return Intrinsics(K=K, dist=np.asarray(dist, float).ravel(), width=width, height=height,
                      rms_px=float(rms))
