"""Rectifying raw stereo captures (FLSea, SQUID) from a calibration .mat, with their depth.

A rig is read from a MATLAB ``.mat`` file holding either OpenCV-style arrays
(``K1 K2 D1 D2 R T``, or ``cameraMatrix1/2 distCoeffs1/2 R T``) or a MATLAB
``stereoParameters``: the object itself as MATLAB saves it (v7 or v7.3; its
stored properties are read with mat-io, no MATLAB needed) or a struct saved
with ``toStruct`` (``CameraParameters1/2`` with ``IntrinsicMatrix`` or ``K``,
``RadialDistortion``, ``TangentialDistortion``; ``RotationOfCamera2``,
``TranslationOfCamera2``). MATLAB's conventions are converted: ``IntrinsicMatrix``
is transposed, and both it and ``K`` hold a 1-based principal point (MATLAB's
first pixel centre is (1, 1)). The translation unit is taken from
``translation_unit`` ("m" or "mm"; "auto" reads more than 5 units as
millimetres) and recorded.

Depth follows the rotation: a rectified pixel's ray ``r = K_rect^-1 [u v 1]``
is ``R1^T r`` in the raw camera, so ``z_rect = z_raw / (R1^T r)_z``. Range is
invariant under rotation, so a range map becomes ``z_rect = range / |r|``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np

from ...errors import InputError
from ...geometry import pixel_rays, ray_norm
from ...sample import Calibration

_KEYSETS = [("K1", "K2", "D1", "D2"), ("cameraMatrix1", "cameraMatrix2", "distCoeffs1", "distCoeffs2"),
            ("M1", "M2", "D1", "D2")]
EXPECTED_MAT = ("a .mat with K1 K2 D1 D2 R T (or cameraMatrix1/2 distCoeffs1/2 R T), "
                "or a MATLAB stereoParameters struct (CameraParameters1/2, RotationOfCamera2, TranslationOfCamera2)")


@dataclass(frozen=True)
class StereoRig:
    """Raw intrinsics, distortion (OpenCV order k1 k2 p1 p2 k3) and right-from-left pose (metres)."""

    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    R: np.ndarray
    T: np.ndarray
    translation_unit: str = "m"


def _matlab_camera(cam) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(cam, MatlabObject):
        raise InputError(f"the camera {cam.name} is a MATLAB {cam.cls} object whose properties could not be read; "
                         f"{EXPORT_HINT}")
    if hasattr(cam, "K"):  # MATLAB R2022b+: K = IntrinsicMatrix', still in MATLAB's 1-based pixel coordinates
        K = np.asarray(cam.K, dtype=np.float64).reshape(3, 3).copy()
    elif hasattr(cam, "IntrinsicMatrix"):
        K = np.asarray(cam.IntrinsicMatrix, dtype=np.float64).reshape(3, 3).T.copy()
    else:
        raise InputError("calibration struct camera has neither K nor IntrinsicMatrix")
    K[0, 2] -= 1.0  # MATLAB pixel centres are 1-based
    K[1, 2] -= 1.0
    radial = np.asarray(getattr(cam, "RadialDistortion", [0, 0]), dtype=np.float64).ravel()
    tangential = np.asarray(getattr(cam, "TangentialDistortion", [0, 0]), dtype=np.float64).ravel()
    k = np.zeros(3)
    k[: min(3, radial.size)] = radial[:3]
    t = np.zeros(2)
    t[: min(2, tangential.size)] = tangential[:2]
    return K, np.array([k[0], k[1], t[0], t[1], k[2]])


def _unit(T: np.ndarray, translation_unit: str) -> tuple[np.ndarray, str]:
    if translation_unit == "auto":
        translation_unit = "mm" if np.linalg.norm(T) > 5.0 else "m"
    if translation_unit not in ("m", "mm"):
        raise InputError(f"translation_unit must be m, mm or auto, got {translation_unit!r}")
    return (T / 1000.0 if translation_unit == "mm" else T), translation_unit


class MatlabObject:
    """A MATLAB object whose stored properties could not be read (see :func:`read_mat`)."""

    def __init__(self, name: str, cls: str) -> None:
        self.name, self.cls = name, cls


EXPORT_HINT = ("export it as a struct in MATLAB: s = toStruct(stereoParams); "
               "save('stereoParams_struct.mat', '-struct', 's'); and put that file beside it")


def _plain(value):
    """mat-io's reading of a variable as plain Python: objects and structs as attribute namespaces.

    A MATLAB object keeps its stored properties; a class that saves itself through ``saveobj``
    (``stereoParameters``, ``cameraParameters``) stores one property, ``any``, holding what
    ``saveobj`` returned, which is unwrapped. Nested objects are converted the same way.
    """
    from matio.utils.matclass import MatlabOpaque

    if isinstance(value, MatlabOpaque):
        props = value.properties if isinstance(value.properties, dict) else {}
        if set(props) == {"any"}:
            inner = _plain(props["any"])
            return inner if isinstance(inner, SimpleNamespace) else SimpleNamespace(any=inner)
        return SimpleNamespace(**{k: _plain(v) for k, v in props.items()})
    if isinstance(value, np.ndarray) and value.dtype.names:
        if value.size != 1:
            return value
        rec = value.reshape(-1)[0]
        return SimpleNamespace(**{k: _plain(rec[k]) for k in value.dtype.names})
    if isinstance(value, np.ndarray) and value.dtype == object:
        return _plain(value.reshape(-1)[0]) if value.size == 1 else value
    return value


def _read_objects(path: Path) -> dict[str, object]:
    """Every variable of a .mat holding MATLAB objects, their stored properties read with mat-io."""
    try:
        import warnings

        with warnings.catch_warnings():  # mat-io sets a pandas option on import, with a deprecation warning
            warnings.simplefilter("ignore")
            from matio import load_from_mat
    except ImportError:
        raise InputError(f"{path} holds MATLAB objects; reading them needs mat-io (pip install mat-io)") from None
    try:
        found = load_from_mat(str(path))
    except Exception as exc:  # mat-io raises many types for layouts it does not know
        raise InputError(f"{path} holds MATLAB objects that mat-io could not read "
                         f"({type(exc).__name__}: {str(exc).splitlines()[0][:120] if str(exc) else ''}); "
                         f"{EXPORT_HINT}") from None
    return {k: _plain(v) for k, v in found.items() if not k.startswith("__")}


def _h5_value(name: str, node):
    import h5py

    if isinstance(node, h5py.Group):
        out = SimpleNamespace()
        for key, child in node.items():
            if not key.startswith("#"):
                setattr(out, key, _h5_value(key, child))
        return out
    cls = node.attrs.get("MATLAB_class", b"")
    cls = cls.decode() if isinstance(cls, bytes) else str(cls)
    if "MATLAB_object_decode" in node.attrs or cls not in ("", "double", "single", "int8", "uint8", "int16",
                                                            "uint16", "int32", "uint32", "int64", "uint64",
                                                            "logical", "char"):
        return MatlabObject(name, cls or "object")
    arr = np.asarray(node[()])
    return arr.T if arr.ndim >= 2 else arr  # HDF5 holds MATLAB's column-major arrays transposed


def read_mat(path: str | Path) -> dict[str, object]:
    """The variables of a .mat file: v4-v7 through scipy, v7.3 (HDF5) through h5py.

    Arrays come back in MATLAB's orientation, structs as attribute objects;
    MATLAB objects that only MATLAB decodes as :class:`MatlabObject`.
    """
    import scipy.io

    path = Path(path)
    try:
        import h5py

        is_h5 = h5py.is_hdf5(str(path))
    except ImportError:
        h5py, is_h5 = None, False
    if is_h5:
        try:
            with h5py.File(str(path), "r") as f:
                out = {k: _h5_value(k, v) for k, v in f.items() if not k.startswith("#")}
        except OSError as exc:
            raise InputError(f"cannot read calibration {path}: {exc}") from None
        return _read_objects(path) if _has_object(out) else out
    try:
        mat = scipy.io.loadmat(str(path), squeeze_me=True, struct_as_record=False)
    except NotImplementedError:  # v7.3 without h5py
        raise InputError(f"cannot read {path}: a MATLAB v7.3 (HDF5) file needs h5py (pip install h5py)") from None
    except (ValueError, OSError) as exc:
        raise InputError(f"cannot read calibration {path}: {exc}") from None
    out: dict[str, object] = {}
    opaque = getattr(scipy.io.matlab, "MatlabOpaque", ())
    for k, v in mat.items():
        if k.startswith("__"):
            continue
        # scipy does not decode MATLAB objects; mat-io reads their stored properties below
        out[k] = MatlabObject(k, "object") if opaque and isinstance(v, opaque) else _from_scipy(v)
    return _read_objects(path) if _has_object(out) else out


def _from_scipy(value):
    """scipy's structs (``mat_struct``) as attribute namespaces, like the other readers'."""
    if hasattr(value, "_fieldnames"):
        return SimpleNamespace(**{k: _from_scipy(getattr(value, k)) for k in value._fieldnames})
    return value


def _has_object(variables: dict[str, object]) -> bool:
    def walk(v) -> bool:
        if isinstance(v, MatlabObject):
            return True
        if isinstance(v, SimpleNamespace):
            return any(walk(x) for x in vars(v).values())
        return False
    return any(walk(v) for v in variables.values())


def _folder_variables(folder: Path) -> dict[str, object]:
    """A calibration split over several files (FLSea: CameraParameters1.mat, CameraParameters2.mat,
    ExtrinsicParameters.mat), merged into one set of variables."""
    merged: dict[str, object] = {}
    for mat in sorted(folder.glob("*.mat")):
        found = read_mat(mat)
        if mat.stem in ("CameraParameters1", "CameraParameters2"):
            # the camera is the variable named like the file, else the file's one struct or object
            # whatever its name, else the file's own variables (IntrinsicMatrix, ... saved with -struct)
            inner = found.get(mat.stem)
            if not isinstance(inner, SimpleNamespace):
                structs = [v for v in found.values() if isinstance(v, SimpleNamespace)]
                inner = structs[0] if len(structs) == 1 else SimpleNamespace(**found)
            merged[mat.stem] = inner
            continue
        for k, v in found.items():
            if isinstance(v, SimpleNamespace) and hasattr(v, "RotationOfCamera2"):
                merged.update(vars(v))
            else:
                merged.setdefault(k, v)
    return merged


def load_rig(path: str | Path, translation_unit: str = "auto") -> StereoRig:
    """Read a :class:`StereoRig` from a calibration .mat, or a folder of them (see the module docstring)."""
    path = Path(path)
    keys = _folder_variables(path) if path.is_dir() else read_mat(path)
    objects = [v for v in keys.values() if isinstance(v, MatlabObject)]
    for k1, k2, d1, d2 in _KEYSETS:
        if all(k in keys for k in (k1, k2, "R", "T")):
            T, unit = _unit(np.asarray(keys["T"], dtype=np.float64).reshape(3), translation_unit)
            return StereoRig(
                K1=np.asarray(keys[k1], dtype=np.float64).reshape(3, 3),
                D1=np.asarray(keys.get(d1, np.zeros(5)), dtype=np.float64).ravel(),
                K2=np.asarray(keys[k2], dtype=np.float64).reshape(3, 3),
                D2=np.asarray(keys.get(d2, np.zeros(5)), dtype=np.float64).ravel(),
                R=np.asarray(keys["R"], dtype=np.float64).reshape(3, 3), T=T, translation_unit=unit)
    structs = [v for v in keys.values() if hasattr(v, "CameraParameters1")]
    if "CameraParameters1" in keys:
        structs.insert(0, SimpleNamespace(**keys))
    if structs:
        s = structs[0]
        missing = [n for n in ("CameraParameters2", "RotationOfCamera2", "TranslationOfCamera2") if not hasattr(s, n)]
        if missing:
            raise InputError(f"{path}: stereo calibration without {', '.join(missing)}")
        K1, D1 = _matlab_camera(s.CameraParameters1)
        K2, D2 = _matlab_camera(s.CameraParameters2)
        # MATLAB uses row vectors, x2 = x1 * R + t, so OpenCV's R is the transpose.
        R = np.asarray(s.RotationOfCamera2, dtype=np.float64).reshape(3, 3).T
        T, unit = _unit(np.asarray(s.TranslationOfCamera2, dtype=np.float64).reshape(3), translation_unit)
        return StereoRig(K1=K1, D1=D1, K2=K2, D2=D2, R=R, T=T, translation_unit=unit)
    if objects:
        o = objects[0]
        raise InputError(f"{path} holds a MATLAB {o.cls} object ({o.name}), which only MATLAB can read; {EXPORT_HINT}")
    raise InputError(f"{path}: not a stereo calibration: expected {EXPECTED_MAT}; found keys "
                     f"{', '.join(sorted(keys)) or 'none'}")


@dataclass(frozen=True)
class Rectification:
    """Maps from rectified pixels to raw ones, and the rectified pair's calibration."""

    map_left: tuple[np.ndarray, np.ndarray]
    map_right: tuple[np.ndarray, np.ndarray]
    R1: np.ndarray
    calibration: Calibration


def rectification(rig: StereoRig, width: int, height: int) -> Rectification:
    R1, R2, P1, P2, _Q, _r1, _r2 = cv2.stereoRectify(
        rig.K1, rig.D1, rig.K2, rig.D2, (width, height), rig.R, rig.T.reshape(3, 1),
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    ml = cv2.initUndistortRectifyMap(rig.K1, rig.D1, R1, P1, (width, height), cv2.CV_32FC1)
    mr = cv2.initUndistortRectifyMap(rig.K2, rig.D2, R2, P2, (width, height), cv2.CV_32FC1)
    f = float(P1[0, 0])
    baseline = float(-P2[0, 3] / P2[0, 0])
    if baseline <= 0:
        raise InputError(f"calibration puts the right camera to the left (baseline {baseline:.4f} m): "
                         "are left and right swapped?")
    calib = Calibration(fx=f, fy=float(P1[1, 1]), cx=float(P1[0, 2]), cy=float(P1[1, 2]), baseline=baseline)
    return Rectification(ml, mr, R1, calib)


def remap_image(image: np.ndarray, maps) -> np.ndarray:
    return cv2.remap(image, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def remap_nearest(field: np.ndarray, maps) -> np.ndarray:
    """Nearest-neighbour resampling of a depth/range map (NaN outside and where unknown)."""
    f = np.where(np.isfinite(field) & (field > 0), field, np.nan).astype(np.float32)
    return cv2.remap(f, maps[0], maps[1], cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=float("nan"))


def rectified_depth_from_depth(depth_raw: np.ndarray, rect: Rectification) -> np.ndarray:
    """Planar depth in the rectified left camera from the raw left camera's planar depth."""
    h, w = depth_raw.shape
    z = remap_nearest(depth_raw, rect.map_left)
    raw_z = pixel_rays(h, w, rect.calibration) @ rect.R1[:, 2]  # (R1^T r)_z = (column 2 of R1) . r
    return (z / raw_z).astype(np.float32)


def rectified_depth_from_range(range_raw: np.ndarray, rect: Rectification) -> np.ndarray:
    """Planar depth in the rectified left camera from the raw left camera's range (distance along rays)."""
    h, w = range_raw.shape
    r = remap_nearest(range_raw, rect.map_left)
    return (r / ray_norm(h, w, rect.calibration)).astype(np.float32)


def read_tiff(path: Path) -> np.ndarray:
    """A TIFF as stored (8/16-bit or float; colour as RGB)."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"cannot read TIFF {path}")
    if img.ndim == 3 and img.shape[2] >= 3:
        img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2RGB)
    return img


def to_rgb01(img: np.ndarray) -> np.ndarray:
    """A raw capture as float RGB in [0, 1] (grey repeated into three channels)."""
    from ...sample import as_float

    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return np.clip(as_float(img), 0.0, 1.0)
