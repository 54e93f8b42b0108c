"""Finding a board's corners in images, and one corner order across all stations.

Detection
    Checkerboard: ``cv2.findChessboardCornersSB`` (the sector-based detector) on the image,
    then on its negative (a board printed with a black border, which its authors invert the
    images for), then ``cv2.findChessboardCorners`` on the image and on the negative
    (:data:`CHECKERBOARD_DETECTORS`); whichever finds it, ``cv2.cornerSubPix`` refines the
    corners on the image, and the detection's status names the detector.  ChArUco:
    OpenCV's ``aruco.CharucoDetector`` (partial views allowed: any corner whose neighbouring
    markers are found).  Rows are ``[id, u, v]``: a checkerboard's id ``k = x + cols * y`` in
    the order OpenCV returns them (``cols`` per row), a ChArUco corner's id is OpenCV's.
    Each checkerboard detection is first put in a canonical order: corner 0 is the one of the
    two extreme corners nearer the image's top-left.

The 180 deg ambiguity
    A checkerboard with both counts odd or both even looks the same turned 180 deg (a square
    one also turned 90 deg), so a detector returns its corners in either order, and the
    canonical rule above only holds while the camera does not roll much.  A wrong order moves
    the board's frame by the turn at that station and silently ruins a calibration.
    :func:`consistent_order` fixes it with an invariant of ``A X = X B``: the rotation angle of
    the relative camera motion between stations i and j equals that of the relative flange
    motion, whatever the unknown hand-eye pose (they are conjugate), and the same for both
    setups (the angle between two rotations does not depend on the side they are composed on):

    .. math:: \\angle(R^{cam}_i{}^T R^{cam}_j) = \\angle(R^{fl}_i{}^T R^{fl}_j).

    With the camera from ``calibrateCamera`` (which a relabelling by a symmetry of the board
    does not change), each station's ``camera_T_target`` is solved once by PnP; relabelling by a
    symmetry S gives ``camera_T_target @ inv(S)``.  For each reference station r, every other
    station takes the order whose angle to r best matches the robot's; the reference whose
    choice explains all pairs best wins; then the whole labelling is turned so that as few
    stations as possible change from their detected order.  What was done is reported
    (:class:`OrderReport`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..io.dataset import Dataset
from ..errors import DegenerateMotionError, InvalidInputError
from ..core.geometry import inv_T, log_so3, make_T, project_to_so3
from ..core.target import Charuco, Checkerboard, Target, board_stations

Array = NDArray[np.float64]
log = logging.getLogger(__name__)

#: a station's order is called ambiguous when its two best orders explain the reference pair
#: within this much of each other [deg] (PnP rotations are good to ~0.1-0.5 deg)
AMBIGUOUS_MARGIN_DEG = 3.0
#: cornerSubPix's half window: this share of the corner spacing, at most SUBPIX_HALF_WINDOW_MAX px
SUBPIX_WINDOW_SHARE = 0.35
SUBPIX_HALF_WINDOW_MAX = 11
#: ChArUco: cornerSubPix's half window, this share of the distance to the nearest marker corner
CHARUCO_WINDOW_SHARE = 0.7
#: at most this many candidate reference stations (a large capture's work stays O(n^2))
MAX_REFERENCES = 25
#: a pair's angle mismatch counts at most this much in a labelling's score [deg] (robust to outliers)
PAIR_CAP_DEG = 10.0


@dataclass(frozen=True, kw_only=True)
class BoardDetection:
    """The result of looking for the board in one image.

    ``corners``: (k, 3) rows ``[id, u, v]`` [px], None when not found.  ``status``: why not
    (``"board not found ..."``, ``"unreadable image: ..."``, ``"wrong image size ..."``), or
    ``"ok: <detector>"``, naming the one that found it (``"ok: findChessboardCornersSB on the
    negative"``).  ``quality``: ``n_corners``, ``square_px`` (median distance between
    neighbouring corners), ``detector`` (1-4 the :data:`CHECKERBOARD_DETECTORS` in order:
    findChessboardCornersSB, on the negative, findChessboardCorners, on the negative; 5 ChArUco).
    """

    corners: Array | None
    status: str
    quality: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.corners is not None


# --------------------------------------------------------------------------- detection


def charuco_board(target: Charuco) -> Any:
    """OpenCV's ``aruco.CharucoBoard`` of a Charuco target (squares = inner corners + 1)."""
    import cv2

    try:
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, target.dictionary))
    except AttributeError:
        raise InvalidInputError(f"target.dictionary: unknown OpenCV dictionary {target.dictionary!r}") from None
    return cv2.aruco.CharucoBoard((target.cols + 1, target.rows + 1), target.square, target.marker, dictionary)


def _square_px(uv: Array) -> float:
    if len(uv) < 2:
        return math.nan
    d = np.linalg.norm(uv[:, None, :] - uv[None, :, :], axis=2)
    np.fill_diagonal(d, np.inf)
    return float(np.median(d.min(axis=1)))


def _grey(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    import cv2

    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise InvalidInputError(f"image: expected uint8 pixels, got {image.dtype}")
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    return np.ascontiguousarray(image)


def detect_board(image: NDArray[np.uint8], target: Target) -> BoardDetection:
    """Find the board's corners in one image (grey or BGR uint8).  See the module docstring."""
    import cv2

    grey = _grey(image)
    if isinstance(target, Checkerboard):
        found = find_checkerboard(grey, (target.cols, target.rows))
        if found is None:
            return BoardDetection(corners=None, status="board not found (by any of: "
                                  + ", ".join(n for n, _, _ in CHECKERBOARD_DETECTORS) + ")")
        detector, uv = found
        # cornerSubPix also after the SB detector: on rendered boards through a lens it halves
        # the error (0.07-0.11 px RMS -> 0.03-0.05 px); the window stays within a square.  Its
        # gradients do not depend on the polarity: the image itself is refined, whichever found it
        half = int(max(2, min(SUBPIX_HALF_WINDOW_MAX, round(SUBPIX_WINDOW_SHARE * _square_px(uv.reshape(-1, 2))))))
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
        uv = cv2.cornerSubPix(grey, uv.astype(np.float32).reshape(-1, 1, 2), (half, half), (-1, -1), crit)
        uv = uv.reshape(-1, 2).astype(np.float64)
        # canonical order: corner 0 nearer the image's top-left.  OpenCV orders a board with one
        # order by its colours, which the negative swaps (a 180 deg turn of the labels): the rule
        # gives the normal and the inverted detection one order
        if uv[-1].sum() < uv[0].sum():
            uv = uv[::-1].copy()
        ids = np.arange(len(uv), dtype=np.float64)
        name = detector
        detector_code = float(1 + [n for n, _, _ in CHECKERBOARD_DETECTORS].index(detector))
    elif isinstance(target, Charuco):
        name, detector_code = "aruco.CharucoDetector", float(len(CHECKERBOARD_DETECTORS) + 1)
        params = cv2.aruco.CharucoParameters()
        params.tryRefineMarkers = True
        det = cv2.aruco.CharucoDetector(charuco_board(target), params)
        ch_corners, ch_ids, marker_corners, _ = det.detectBoard(grey)
        if ch_ids is None or len(ch_ids) == 0:
            return BoardDetection(corners=None, status="board not found")
        ch_corners = _refine_charuco(grey, ch_corners.reshape(-1, 2), marker_corners)
        uv = ch_corners.reshape(-1, 2).astype(np.float64)
        ids = ch_ids.reshape(-1).astype(np.float64)
        order = np.argsort(ids)
        uv, ids = uv[order], ids[order]
    else:
        raise InvalidInputError(f"target.type: cannot detect a {target.type} target in images "
                                f"(checkerboard or charuco)")
    corners = np.column_stack([ids, uv])
    return BoardDetection(corners=corners, status=f"ok: {name}",
                          quality={"n_corners": float(len(corners)), "square_px": _square_px(uv),
                                   "detector": detector_code})


def _sb(grey: NDArray[np.uint8], size: tuple[int, int], exhaustive: bool) -> Any:
    import cv2

    flags = cv2.CALIB_CB_NORMALIZE_IMAGE | (cv2.CALIB_CB_EXHAUSTIVE if exhaustive else 0)
    return cv2.findChessboardCornersSB(grey, size, flags=flags)


def _classic(grey: NDArray[np.uint8], size: tuple[int, int], exhaustive: bool) -> Any:
    import cv2

    return cv2.findChessboardCorners(grey, size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)


#: the checkerboard detectors, tried in this order: (name, function, on the negative).  A board
#: printed with a black border (its authors invert the images) is found on the negative.
CHECKERBOARD_DETECTORS = (
    ("findChessboardCornersSB", _sb, False),
    ("findChessboardCornersSB on the negative", _sb, True),
    ("findChessboardCorners", _classic, False),
    ("findChessboardCorners on the negative", _classic, True),
)


def find_checkerboard(grey: NDArray[np.uint8], size: tuple[int, int]) -> tuple[str, Array] | None:
    """``(detector name, corners (k, 2) in OpenCV's order)`` of the first of
    :data:`CHECKERBOARD_DETECTORS` that finds the board, or None.

    ``findChessboardCornersSB`` runs its fast pass (0.2 s on a 1440x1080 image; CALIB_CB_ACCURACY
    would take 0.8 s, and cornerSubPix afterwards does as well) on the image and on its negative
    before its exhaustive pass on either; the classic detector comes last.
    """
    negative = None
    for exhaustive in (False, True):
        for name, fn, neg in CHECKERBOARD_DETECTORS:
            if fn is _classic and exhaustive is False:
                continue   # the classic detector after both SB passes
            if neg and negative is None:
                negative = np.ascontiguousarray(255 - grey)
            found, uv = fn(negative if neg else grey, size, exhaustive)
            if found:
                return name, np.asarray(uv, np.float64).reshape(-1, 2)
    return None


def _refine_charuco(grey: NDArray[np.uint8], uv: Array, marker_corners: Any) -> Array:
    """cornerSubPix again, each corner with a window that stays clear of the markers next to it.

    OpenCV's own refinement window can reach into the markers beside a corner, which pulls it
    by 0.1-1.6 px on slanted views (rendered boards); here each corner's half window is
    ``CHARUCO_WINDOW_SHARE`` of the Chebyshev distance to the nearest detected marker corner.
    """
    import cv2

    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    mk = (np.concatenate([np.asarray(m, float).reshape(-1, 2) for m in marker_corners])
          if marker_corners is not None and len(marker_corners) else np.zeros((0, 2)))
    out = uv.astype(np.float64).copy()
    for k, p in enumerate(uv):
        clear = np.abs(mk - p).max(axis=1).min() if len(mk) else 2 * SUBPIX_HALF_WINDOW_MAX
        half = int(min(SUBPIX_HALF_WINDOW_MAX, math.floor(CHARUCO_WINDOW_SHARE * clear)))
        if half < 2:
            continue  # too little room: keep OpenCV's refinement
        out[k] = cv2.cornerSubPix(grey, p.astype(np.float32).reshape(1, 1, 2), (half, half), (-1, -1),
                                  crit).reshape(2)
    return out


def detect_boards(paths: list, target: Target, image_size: tuple[int, int] | None = None,
                  workers: int = 2, progress: bool = False) -> list[BoardDetection]:
    """Detect the board in many image files, on ``workers`` processes, in order.

    The pool is vision/marker.py's pattern: workers from a fork server (POSIX) or spawned, never
    bare-forked (a fork after OpenCV's thread pool has run deadlocks), so a script must call
    this under ``if __name__ == "__main__":``.  A problem with one image (missing, unreadable,
    wrong size) is that image's BoardDetection with a status naming it, never an exception.
    """
    paths = [str(p) for p in paths]
    size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
    if workers > 1 and len(paths) > 1:
        import concurrent.futures as cf
        import multiprocessing as mp

        method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        ctx = mp.get_context(method)
        if method == "forkserver":
            ctx.set_forkserver_preload(["cv2", "numpy", "fg_handeye.vision.board"])
        try:
            with cf.ProcessPoolExecutor(max_workers=min(workers, len(paths)), mp_context=ctx,
                                        initializer=_worker_init) as pool:
                out = list(pool.map(_detect_file, paths, [target] * len(paths), [size] * len(paths)))
            if progress:
                log.info("detected the board in %d images", len(out))
            return out
        except cf.process.BrokenProcessPool as e:
            log.warning("board detection workers failed (%s); detecting in this process. A script that "
                        "calls detect_boards must do so under 'if __name__ == \"__main__\":'", e)
    return [_detect_file(p, target, size) for p in paths]


def _worker_init() -> None:
    import cv2

    cv2.setNumThreads(1)  # one process per core already


def _detect_file(path: str, target: Target, size: tuple[int, int] | None) -> BoardDetection:
    from .marker import read_image

    try:
        image = read_image(path)
    except InvalidInputError as e:
        return BoardDetection(corners=None, status=f"unreadable image: {e}")
    if size is not None and (image.shape[1], image.shape[0]) != size:
        return BoardDetection(corners=None, status=f"wrong image size {image.shape[1]}x{image.shape[0]}, "
                                                    f"expected {size[0]}x{size[1]}")
    return detect_board(image, target)


# --------------------------------------------------------------------------- corner order


@dataclass(frozen=True, kw_only=True)
class OrderReport:
    """What :func:`consistent_order` did."""

    reference: str | None                 # the station the others were matched to
    changed: dict[str, int] = field(default_factory=dict)   # station id -> turn applied (deg)
    ambiguous: tuple[str, ...] = ()       # stations whose order the motions barely decide
    mismatch_deg: float = math.nan        # RMS over pairs of |angle(camera motion) - angle(flange motion)|
    n_stations: int = 0
    note: str = ""                        # set where the order could not be checked

    def summary(self) -> str:
        if self.note:
            return self.note
        if self.reference is None:
            return "corner order: nothing to decide (the board's corners have one order)"
        items = [f"{k}: {v} deg" for k, v in self.changed.items()]
        listed = ", ".join(items[:10]) + (f", ... ({len(items) - 10} more)" if len(items) > 10 else "")
        text = (f"corner order: {len(self.changed)} of {self.n_stations} stations relabelled to agree with "
                f"station {self.reference}" + (f" ({listed})" if self.changed else "")
                + f"; camera and flange rotation angles then agree to {self.mismatch_deg:.2f} deg RMS")
        if self.ambiguous:
            text += f"; weakly decided: {', '.join(self.ambiguous[:10])}" + (", ..." if len(self.ambiguous) > 10 else "")
        return text


def symmetry_pose(points: Array, perm: NDArray[np.intp]) -> Array:
    """``S`` with ``points[perm] = S(points)`` (Kabsch)."""
    a, b = points, points[perm]
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    U, _, Vt = np.linalg.svd((b - cb).T @ (a - ca))
    R = project_to_so3(U @ Vt)
    return make_T(R, cb - R @ ca)


def _angle(Ra: Array, Rb: Array) -> Array:
    """Rotation angles (rad) between stacks of rotations (..., 3, 3)."""
    c = (np.einsum("...ji,...ji->...", Ra, Rb) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def consistent_order(ds: Dataset, camera: Any = None) -> tuple[Dataset, OrderReport]:
    """Relabel each station's corners so that one order holds across stations (module docstring).

    Parameters
    ----------
    ds : Dataset
        A board dataset whose stations have ``corners``.
    camera : vision.opencv_handeye.CameraModel, optional
        Intrinsics and lens; default ``calibrateCamera`` on the corners.

    Returns
    -------
    (Dataset, OrderReport)
        The dataset with relabelled corners, and what was done.
    """
    from .opencv_handeye import calibrate_camera, solve_pnp

    target = ds.target
    perms = target.symmetries() if target is not None else []
    used, _ = board_stations(ds.stations, target)
    if len(perms) < 2:
        return ds, OrderReport(reference=None, n_stations=len(used))
    if len(used) < 3:
        report = OrderReport(reference=None, n_stations=len(used),
                             note=f"corner order: NOT checked: {len(used)} stations with corners, the check "
                                  f"needs at least 3 (the detected orders are kept)")
        log.warning("%s", report.note)
        return ds, report
    camera = camera if camera is not None else calibrate_camera(ds, used)
    pts = target.all_points()
    S = [symmetry_pose(pts, p) for p in perms]
    n, m = len(used), len(perms)
    # R_cam[i, s]: camera_R_target of station i relabelled by symmetry s
    R_cam = np.empty((n, m, 3, 3))
    for a, i in enumerate(used):
        T = solve_pnp(ds.stations[i].corners, target, camera, ds.stations[i].id)
        for s in range(m):
            R_cam[a, s] = (T @ inv_T(S[s]))[:3, :3]
    R_fl = np.stack([ds.stations[i].base_T_flange[:3, :3] for i in used])
    d_B = _angle(R_fl[:, None], R_fl[None, :])                        # (n, n)
    cap = math.radians(PAIR_CAP_DEG)
    best = None
    # every station a candidate reference (n^3 work); spread over MAX_REFERENCES in a large capture
    refs = range(n) if n <= MAX_REFERENCES else np.unique(np.linspace(0, n - 1, MAX_REFERENCES).astype(int))
    for r in refs:
        # error of each station's choice against the reference r (with the reference's order kept)
        err = np.abs(_angle(R_cam[r, 0][None, None], R_cam) - d_B[r][:, None])  # (n, m)
        choice = np.argmin(err, axis=1)
        choice[r] = 0
        Rc = R_cam[np.arange(n), choice]
        mis = np.abs(_angle(Rc[:, None], Rc[None, :]) - d_B)
        iu = np.triu_indices(n, 1)
        score = float(np.minimum(mis[iu], cap).mean())
        if best is None or score < best[0]:
            srt = np.sort(err, axis=1)
            margin = srt[:, 1] - srt[:, 0]
            margin[r] = np.inf
            best = (score, r, choice, float(np.sqrt(np.mean(mis[iu] ** 2))), margin)
    _, r, choice, rms, margin = best
    # compose with the global turn g that keeps the most stations in their detected order
    compose = np.array([[_compose_index(perms, s, g) for g in range(m)] for s in range(m)])
    g = int(np.argmax([(compose[choice, gg] == 0).sum() for gg in range(m)]))
    final = compose[choice, g]
    stations = list(ds.stations)
    changed: dict[str, int] = {}
    for a, i in enumerate(used):
        if final[a] != 0:
            st = stations[i]
            c = st.corners.copy()
            c[:, 0] = perms[final[a]][c[:, 0].astype(int)]
            stations[i] = replace(st, corners=c[np.argsort(c[:, 0])])
            changed[st.id] = int(round(math.degrees(np.linalg.norm(log_so3(S[final[a]][:3, :3])))))
    ambiguous = tuple(ds.stations[used[a]].id for a in range(n) if margin[a] < math.radians(AMBIGUOUS_MARGIN_DEG))
    report = OrderReport(reference=ds.stations[used[r]].id, changed=changed, ambiguous=ambiguous,
                         mismatch_deg=math.degrees(rms), n_stations=n)
    log.info("%s", report.summary())
    return replace(ds, stations=tuple(stations)), report


def _compose_index(perms: list[NDArray[np.intp]], s: int, g: int) -> int:
    """Index of the permutation ``k -> perms[g][perms[s][k]]`` (the group is closed)."""
    p = perms[g][perms[s]]
    for k, q in enumerate(perms):
        if np.array_equal(p, q):
            return k
    raise AssertionError("the board's symmetries are not a group")


# --------------------------------------------------------------------------- datasets


def detect_dataset_boards(ds: Dataset, *, workers: int = 2, progress: bool = False, camera: Any = None,
                          fix_order: bool = True) -> tuple[Dataset, dict[str, str], OrderReport]:
    """Find the board in the images of the stations that give an image but no corners, then make
    the corner order consistent across stations.

    Images are read relative to the dataset file's folder.  Returns the dataset with ``corners``
    (and each station's ``detection``), the reasons by station id where the board was not found,
    and the :class:`OrderReport`.

    Raises
    ------
    InvalidInputError
        The dataset has no board target.
    DegenerateMotionError
        The board was found in no image at all.
    """
    target = ds.target
    if not isinstance(target, (Checkerboard, Charuco)):
        raise InvalidInputError(f"{ds.name}: field target: expected a checkerboard or charuco target to "
                                f"detect in the images, got {getattr(target, 'type', None)!r}")
    need = [i for i, s in enumerate(ds.stations) if s.corners is None and s.image is not None]
    folder = ds.path.parent if ds.path is not None else Path(".")
    dets = detect_boards([folder / ds.stations[i].image for i in need], target, ds.image_size,
                         workers=workers, progress=progress)
    stations = list(ds.stations)
    reasons: dict[str, str] = {}
    for i, d in zip(need, dets):
        info = {"status": d.status, "quality": {k: float(v) for k, v in d.quality.items() if np.isfinite(v)}}
        stations[i] = replace(stations[i], corners=d.corners, detection=info)
        if d.corners is None:
            reasons[stations[i].id] = f"board not found in {stations[i].image}: {d.status}"
    if need and len(reasons) == len(need) and not any(s.corners is not None for s in stations):
        raise DegenerateMotionError(f"{ds.name}: the {target.type} ({target.cols} x {target.rows} inner corners) "
                                    f"was found in none of the {len(need)} images; check target.cols/rows "
                                    f"(inner corners, not squares)")
    for sid, why in reasons.items():
        log.warning("skipped station %s: %s", sid, why)
    out = replace(ds, stations=tuple(stations))
    report = OrderReport(reference=None)
    if fix_order:
        out, report = consistent_order(out, camera)
    return out, reasons, report


__all__ = ["BoardDetection", "OrderReport", "CHECKERBOARD_DETECTORS", "find_checkerboard", "detect_board", "detect_boards", "consistent_order",
           "detect_dataset_boards"]
