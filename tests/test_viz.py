"""viz: log to an .rrd, read it back, and check entities, archetypes and values (rerun-sdk 0.41)."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from fg_handeye import calibrate, simulate
from fg_handeye.solve.options import Options
from fg_handeye.inspect import rerun as viz  # noqa: E402
from fg_handeye.io.dataset import Setup  # noqa: E402
from fg_handeye.errors import InvalidInputError  # noqa: E402
from fg_handeye.core.geometry import quat_xyzw_to_matrix  # noqa: E402

rr.set_strict_mode(True)  # a malformed archetype raises instead of warning

SKIPPED = 2   # index of the station whose pixel we remove
OUTLIER = 4   # index of the station we flag as an outlier


def _scene(setup: Setup, tmp_path: Path):
    """A small simulated capture with one skipped station, one outlier, one image and one missing image."""
    ds, _ = simulate(setup=setup, seed=3, n_translations=6, n_rotations=6, image_size=(640, 480))
    st = list(ds.stations)
    st[SKIPPED] = replace(st[SKIPPED], uv_px=None)
    img = np.full((480, 640, 3), 128, np.uint8)
    (tmp_path / "images").mkdir(exist_ok=True)
    import cv2

    cv2.imwrite(str(tmp_path / "images" / "s000.png"), img)
    st[0] = replace(st[0], image="images/s000.png")
    st[1] = replace(st[1], image="images/missing.png")      # absent: skipped gracefully
    ds = replace(ds, stations=tuple(st), path=tmp_path / "dataset.yaml")
    cal = calibrate(ds, Options(distortion="none"))   # the pinhole recording (the default carries a lens)
    flagged = list(cal.stations)
    flagged[OUTLIER] = replace(flagged[OUTLIER], outlier=True, used=True)
    cal = replace(cal, stations=tuple(flagged))
    return ds, cal


def _log(tmp_path: Path, ds, cal) -> Path:
    p = tmp_path / "v.rrd"
    rec = rr.RecordingStream("fg_handeye_test")
    rec.save(p, default_blueprint=viz.blueprint(ds, cal))
    viz.log_calibration(rec, ds, cal)
    rec.disconnect()  # the footer is written only here; flush() is not enough
    return p


def _columns(store) -> dict[str, list[dict]]:
    """entity path -> list of chunks, each {column name: list of values} (log_time and row ids dropped)."""
    out: dict[str, list[dict]] = {}
    for ch in store.stream().to_chunks():
        rb = ch.to_record_batch()
        cols = {n: rb.column(n).to_pylist() for n in rb.schema.names
                if n not in ("log_time", "rerun.controls.RowId")}
        cols["_static"] = ch.is_static
        out.setdefault(ch.entity_path, []).append(cols)
    return out


def _get(cols, entity: str, column: str, static: bool | None = None) -> list:
    """All rows of one component column of an entity, station-ordered where temporal."""
    rows = []
    for c in cols[entity]:
        if column in c and (static is None or c["_static"] == static):
            if "station" in c:
                rows += sorted(zip(c["station"], c[column]), key=lambda t: t[0])
            else:
                rows += [(None, v) for v in c[column]]
    return rows


@pytest.fixture(scope="module", params=[Setup.EYE_IN_HAND, Setup.EYE_TO_HAND], ids=lambda s: s.value)
def logged(request, tmp_path_factory):
    tmp = tmp_path_factory.mktemp(request.param.value)
    ds, cal = _scene(request.param, tmp)
    p = _log(tmp, ds, cal)
    reader = RrdReader(p)
    store = reader.store()
    return ds, cal, reader, store, _columns(store)


def test_entities_and_archetypes(logged):
    ds, cal, reader, store, cols = logged
    P = viz.entity_paths(ds.setup)
    schema = store.schema()
    paths = set(schema.entity_paths())
    expected = {P.world, P.base, P.flange, P.camera, P.image, P.image + "/observed", P.image + "/reprojected",
                P.image + "/closed_form", P.image + "/residual", P.camera + "/translation_covariance",
                P.camera_closed_form, P.image_closed_form, P.point, P.point_closed_form,
                P.residual_metrics + "/norm", P.residual_metrics + "/du", P.lm_error, P.lm_error_bars,
                P.summary, P.station_log, P.picture, P.ray, P.image + "/border", P.image + "/all_observed"}
    assert expected <= paths, expected - paths
    if ds.setup is Setup.EYE_IN_HAND:
        assert P.camera == "/world/base/flange/camera" and P.point == "/world/base/point"
    else:
        assert P.camera == "/world/base/camera" and P.point == "/world/base/flange/point"
    arch = {a.rsplit(".", 1)[-1] for a in schema.archetypes()}
    assert {"ViewCoordinates", "Transform3D", "TransformAxes3D", "Pinhole", "EncodedImage", "Points2D",
            "LineStrips2D", "Points3D", "Ellipsoids3D", "Scalars", "TextDocument", "TextLog",
            "BarChart"} <= arch
    assert [e.kind for e in reader.blueprints()] == ["blueprint"]


def test_point_and_ellipsoid_values(logged):
    ds, cal, _, _, cols = logged
    P = viz.entity_paths(ds.setup)
    (_, pos), = _get(cols, P.point, "Points3D:positions")
    np.testing.assert_allclose(pos[0], cal.w_p_point, atol=1e-6)  # float32 storage
    (_, pos_cf), = _get(cols, P.point_closed_form, "Points3D:positions")
    np.testing.assert_allclose(pos_cf[0], cal.initial.w_p_point, atol=1e-6)
    # 3 sigma ellipsoid: R diag(half / 3)^2 R^T reproduces the covariance
    (_, half), = _get(cols, P.point, "Ellipsoids3D:half_sizes")
    (_, quat_xyzw), = _get(cols, P.point, "Ellipsoids3D:quaternions")
    (_, centre), = _get(cols, P.point, "Ellipsoids3D:centers")
    R = quat_xyzw_to_matrix(np.array(quat_xyzw[0]))
    cov = R @ np.diag((np.array(half[0]) / 3.0) ** 2) @ R.T
    np.testing.assert_allclose(cov, cal.cov_w_p_point, rtol=1e-4, atol=1e-5 * np.abs(cal.cov_w_p_point).max())
    np.testing.assert_allclose(centre[0], cal.w_p_point, atol=1e-6)
    # hand-eye translation ellipsoid, in the camera entity
    (_, half), = _get(cols, P.camera + "/translation_covariance", "Ellipsoids3D:half_sizes")
    (_, quat_xyzw), = _get(cols, P.camera + "/translation_covariance", "Ellipsoids3D:quaternions")
    R = quat_xyzw_to_matrix(np.array(quat_xyzw[0]))
    C = cal.cov_m_T_camera[3:, 3:]
    np.testing.assert_allclose(R @ np.diag((np.array(half[0]) / 3.0) ** 2) @ R.T, C, rtol=1e-4,
                               atol=1e-5 * np.abs(C).max())


def test_poses_and_pinhole(logged):
    ds, cal, _, _, cols = logged
    P = viz.entity_paths(ds.setup)
    # hand-eye: static, translation + mat3x3 (column-major in Rerun)
    (_, t), = _get(cols, P.camera, "Transform3D:translation")
    (_, m), = _get(cols, P.camera, "Transform3D:mat3x3")
    np.testing.assert_allclose(t[0], cal.m_T_camera[:3, 3], atol=1e-6)
    np.testing.assert_allclose(np.reshape(m[0], (3, 3), order="F"), cal.m_T_camera[:3, :3], atol=1e-6)
    (_, t_cf), = _get(cols, P.camera_closed_form, "Transform3D:translation")
    np.testing.assert_allclose(t_cf[0], cal.initial.m_T_camera[:3, 3], atol=1e-6)
    # one flange pose per station, on the station timeline
    rows = _get(cols, P.flange, "Transform3D:translation")
    assert [s for s, _ in rows] == list(range(len(ds.stations)))
    np.testing.assert_allclose([v[0] for _, v in rows], ds.base_T_flange()[:, :3, 3], atol=1e-6)
    mats = _get(cols, P.flange, "Transform3D:mat3x3")
    np.testing.assert_allclose(np.reshape(mats[5][1][0], (3, 3), order="F"), ds.stations[5].base_T_flange[:3, :3],
                               atol=1e-6)
    # the pinhole is the estimated K (skew included) at the image size
    (_, K), = _get(cols, P.image, "Pinhole:image_from_camera")
    np.testing.assert_allclose(np.reshape(K[0], (3, 3), order="F"), cal.intrinsics.K(), rtol=1e-6)
    (_, res), = _get(cols, P.image, "Pinhole:resolution")
    assert list(res[0]) == list(ds.image_size)
    (_, K0), = _get(cols, P.image_closed_form, "Pinhole:image_from_camera")
    np.testing.assert_allclose(np.reshape(K0[0], (3, 3), order="F"), cal.initial.intrinsics.K(), rtol=1e-6)
    (_, vc), = _get(cols, P.world, "ViewCoordinates:xyz")
    assert vc is not None


def test_image_pixels_and_flags(logged):
    ds, cal, _, _, cols = logged
    P = viz.entity_paths(ds.setup)
    n = len(ds.stations)
    obs = dict(_get(cols, P.image + "/observed", "Points2D:positions"))
    # the skipped station has no observation: cleared there (no position row)
    assert sorted(s for s, v in obs.items() if v) == [i for i in range(n) if i != SKIPPED]
    for i in (0, 5, n - 1):
        np.testing.assert_allclose(obs[i][0], ds.stations[i].uv_px, atol=1e-3)
    rep = dict(_get(cols, P.image + "/reprojected", "Points2D:positions"))
    assert sorted(rep) == list(range(n))  # every station, the skipped one too
    by_id = {s.id: s for s in cal.stations}
    for i in (0, 5, OUTLIER):
        r = by_id[ds.stations[i].id].residual_px
        np.testing.assert_allclose(np.array(obs[i][0]) - np.array(rep[i][0]), r, atol=1e-3)
    strips = dict(_get(cols, P.image + "/residual", "LineStrips2D:strips"))
    np.testing.assert_allclose(strips[5][0], [obs[5][0], rep[5][0]], atol=1e-3)
    cf = dict(_get(cols, P.image + "/closed_form", "Points2D:positions"))
    assert len(cf) == n
    # flags: the outlier is magenta and says so; the skipped station is grey and says why
    labels = dict(_get(cols, P.image + "/observed", "Points2D:labels"))
    assert "outlier" in labels[OUTLIER][0]
    colors = dict(_get(cols, P.image + "/observed", "Points2D:colors"))
    rgba = lambda c: (c >> 24 & 255, c >> 16 & 255, c >> 8 & 255, c & 255)  # noqa: E731
    assert rgba(colors[OUTLIER][0]) == viz.C_OUTLIER
    assert rgba(colors[0][0]) == viz.C_OBSERVED
    rl = dict(_get(cols, P.image + "/reprojected", "Points2D:labels"))
    assert "skipped" in rl[SKIPPED][0] and "no pixel" in rl[SKIPPED][0]
    logs = dict(_get(cols, P.station_log, "TextLog:text"))
    assert "skipped" in logs[SKIPPED][0] and "outlier" in logs[OUTLIER][0]
    # images: station 0 has one, station 1's file is absent (nothing logged), then it is cleared
    blobs = _get(cols, P.picture, "EncodedImage:blob")
    assert [s for s, _ in blobs] == [0]
    assert [s for s, _ in _get(cols, P.picture, "Clear:is_recursive")] == list(range(1, n))
    assert [s for s, _ in _get(cols, P.image + "/observed", "Clear:is_recursive")] == [SKIPPED]
    # the Pinhole is static and never cleared
    assert all(c["_static"] for c in cols[P.image])


def test_plots_and_summary(logged):
    ds, cal, _, _, cols = logged
    P = viz.entity_paths(ds.setup)
    n = len(ds.stations)
    norm = _get(cols, P.residual_metrics + "/norm", "Scalars:scalars")
    assert [s for s, _ in norm] == [i for i in range(n) if i != SKIPPED]
    r = cal.stations[5].residual_px
    np.testing.assert_allclose(dict(norm)[5], [np.hypot(*r)], rtol=1e-9)
    err = _get(cols, P.lm_error, "Scalars:scalars")
    assert len(err) == len(cal.errors) > 1
    for c in cols[P.lm_error]:
        if "iteration" in c:
            assert c["iteration"] == list(range(len(cal.errors)))
            np.testing.assert_allclose(np.ravel(c["Scalars:scalars"]), cal.errors)
    (_, bars), = _get(cols, P.lm_error_bars, "BarChart:values")
    assert bars is not None
    (_, text), = _get(cols, P.summary, "TextDocument:text")
    assert text == [cal.summary()]


def test_ellipsoid_is_a_rotation():
    rng = np.random.default_rng(0)
    for _ in range(20):
        A = rng.normal(size=(3, 3))
        cov = A @ A.T
        half, quat_xyzw = viz.covariance_ellipsoid(cov)
        R = quat_xyzw_to_matrix(quat_xyzw)
        np.testing.assert_allclose(R @ np.diag((half / 3) ** 2) @ R.T, cov, atol=1e-9)


def test_record_save_is_atomic_and_has_blueprint(tmp_path):
    ds, _ = simulate(seed=1, n_translations=6, n_rotations=6, image_size=(640, 480))
    cal = calibrate(ds)
    out = tmp_path / "out.rrd"
    viz.record(ds, cal, save=str(out))
    assert out.is_file() and [p.name for p in tmp_path.iterdir()] == ["out.rrd"]
    assert out.stat().st_mode & 0o044  # not mkstemp's 0600
    reader = RrdReader(out)
    assert reader.blueprints() and "/world/base/flange/camera" in reader.store().schema().entity_paths()
    with pytest.raises(InvalidInputError, match="give save"):
        viz.record(ds, cal)
    with pytest.raises(InvalidInputError, match="does not exist"):
        viz.record(ds, cal, save=str(tmp_path / "nope" / "x.rrd"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rerun_cli() -> str | None:
    """The rerun binary itself (rerun_cli/rerun), not the Python wrapper script that would leave
    the binary running when terminated."""
    try:
        import rerun_cli
    except ImportError:
        return shutil.which("rerun")
    exe = Path(rerun_cli.__file__).with_name("rerun")
    return str(exe) if exe.exists() else shutil.which("rerun")


@pytest.mark.skipif(_rerun_cli() is None, reason="the rerun CLI of rerun-sdk is not on this machine")
@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_record_connect_streams_to_a_viewer_server(tmp_path):
    """--connect URL: a headless `rerun --save` server on loopback receives the recording."""
    ds, _ = simulate(setup=Setup.EYE_TO_HAND, seed=2, n_translations=6, n_rotations=6, image_size=(640, 480))
    cal = calibrate(ds)
    port = _free_port()
    got = tmp_path / "received.rrd"
    proc = subprocess.Popen([_rerun_cli(), "--bind", "127.0.0.1", "--port", str(port), "--save", str(got)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "RERUN_ANALYTICS": "0"}, start_new_session=True)
    try:
        deadline = time.time() + 15
        while time.time() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.1)
        viz.record(ds, cal, connect=f"rerun+http://127.0.0.1:{port}/proxy")
        time.sleep(0.5)
    finally:  # stop the server and anything it started (its own process group)
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=10)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    schema = RrdReader(got).stream().collect().schema()  # the server's file may lack a footer
    assert "/world/base/flange/point" in schema.entity_paths()


# ---------------------------------------------------------------------- the lens

LENS_TRUE = [-0.28, 0.19, 5e-4, -3e-4, 0.0]


@pytest.fixture(scope="module")
def lens_logged(tmp_path_factory):
    from fg_handeye.solve.pipeline import Options
    from fg_handeye.core.camera import make_lens

    tmp = tmp_path_factory.mktemp("lens")
    ds, _ = simulate(seed=3, n_translations=15, n_rotations=15, sigma_px=0.5,
                     lens=make_lens("plumb_bob", LENS_TRUE), lens_in_file="none")
    ds = replace(ds, path=tmp / "dataset.yaml")
    cal = calibrate(ds, Options(distortion="k1k2"))
    p = _log(tmp, ds, cal)
    store = RrdReader(p).store()
    return ds, cal, store, _columns(store)


def _static(cols, entity: str, column: str):
    """The one static value of a column (static chunks of one entity are merged on read, with
    None in the rows of the other archetypes)."""
    (v,) = [v for s, v in _get(cols, entity, column, static=True) if v is not None]
    return v


def test_lens_arrows_are_the_projection_with_minus_without(lens_logged):
    from fg_handeye.core.camera import project
    from fg_handeye.inspect.lens import lens_displacement

    ds, cal, store, cols = lens_logged
    P = viz.entity_paths(ds.setup)
    assert {P.lens, P.lens_displacement} <= set(store.schema().entity_paths())
    assert "Arrows2D" in {a.rsplit(".", 1)[-1] for a in store.schema().archetypes()}
    K5 = cal.intrinsics.vector()
    # in float64 (what viz computes): tail = the pinhole pixel of a ray, tail + arrow = its image
    # pixel through the lens = a grid pixel
    grid = viz.lens_grid(ds.image_size)
    ideal, d = lens_displacement(cal, grid)
    rays = np.linalg.solve(cal.intrinsics.K(), np.c_[ideal, np.ones(len(ideal))].T).T
    np.testing.assert_allclose(project(rays, K5, cal.lens) - project(rays, K5, None), d, atol=1e-6)
    np.testing.assert_allclose(project(rays, K5, None), ideal, atol=1e-9)
    # read back (float32 storage: 1e-4 px at 1000 px is its resolution)
    origins = _static(cols, P.lens_displacement, "Arrows2D:origins")
    vectors = _static(cols, P.lens_displacement, "Arrows2D:vectors")
    o, v = np.array(origins, dtype=np.float64), np.array(vectors, dtype=np.float64)
    assert len(o) == len(grid) == 16 * 9
    np.testing.assert_allclose(o, ideal, atol=2e-4)
    np.testing.assert_allclose(v, d, atol=2e-5)
    np.testing.assert_allclose(o + v, grid, atol=2e-4)
    rays = np.linalg.solve(cal.intrinsics.K(), np.c_[o, np.ones(len(o))].T).T
    np.testing.assert_allclose(project(rays, K5, cal.lens) - o, v, atol=5e-4)
    assert np.hypot(v[:, 0], v[:, 1]).max() > 20           # the lens moves the corners by tens of px
    assert all(c["_static"] for c in cols[P.lens_displacement])


def test_lens_coefficients_and_reprojections(lens_logged):
    from fg_handeye.io.dataset import moving_frame
    from fg_handeye.core.geometry import project_point

    ds, cal, store, cols = lens_logged
    P = viz.entity_paths(ds.setup)
    coef = _static(cols, P.lens, "coefficients")
    np.testing.assert_allclose(coef, cal.lens.coefficients, atol=1e-12)
    est = _static(cols, P.lens, "estimated")
    assert list(est) == [True, True, False, False, False]
    sig = _static(cols, P.lens, "sigma")
    np.testing.assert_allclose(np.array(sig, dtype=float)[:2], cal.std_lens(), rtol=1e-12)
    assert np.all(np.isnan(np.array(sig, dtype=float)[2:]))
    model = _static(cols, P.lens, "model")
    assert model == ["plumb_bob"]
    text = _static(cols, P.lens, "TextDocument:text")
    md = text[0]
    assert "**plumb_bob**" in md and "estimating k1 k2 (--distortion k1k2)" in md
    assert f"| k1 | {cal.lens.coefficients[0]:+.6f} | {cal.std_lens()[0]:.6f} |" in md
    assert "| k3 | +0.000000 | held |" in md
    mt = _static(cols, P.lens, "TextDocument:media_type")
    assert mt == ["text/markdown"]
    # the reprojections go through the lens: cal.project, not the pinhole
    w_T_m = moving_frame(ds.setup, ds.base_T_flange())
    uv_lens, _ = cal.project(w_T_m)
    uv_pin, _ = project_point(w_T_m, cal.m_T_camera, cal.intrinsics.vector(), cal.w_p_point)
    rep = dict(_get(cols, P.image + "/reprojected", "Points2D:positions"))
    got = np.array([rep[i][0] for i in range(len(ds.stations))])
    np.testing.assert_allclose(got, uv_lens, atol=1e-3)
    assert np.abs(got - uv_pin).max() > 1.0                  # a pinhole would be visibly off


def test_pinhole_recording_says_so(logged):
    ds, cal, _, store, cols = logged
    P = viz.entity_paths(ds.setup)
    assert cal.lens is None
    text = _static(cols, P.lens, "TextDocument:text")
    assert "The ideal pinhole was used (no lens distortion)" in text[0]
    assert "(--distortion none)" in text[0]
    assert P.lens_displacement not in set(store.schema().entity_paths())


def test_weak_lens_gets_magnified_arrows(tmp_path):
    """A lens of a few px at the corners: its true-size arrows would be invisible; a magnified
    copy ends at the same image pixels, its factor named."""
    from fg_handeye.solve.pipeline import Options
    from fg_handeye.core.camera import make_lens

    ds, _ = simulate(seed=4, n_translations=10, n_rotations=10, sigma_px=0.5,
                     lens=make_lens("plumb_bob", [-0.01, 0, 0, 0, 0]), lens_in_file="none")
    cal = calibrate(ds, Options(distortion="k1"))
    p = _log(tmp_path, ds, cal)
    cols = _columns(RrdReader(p).store())
    P = viz.entity_paths(ds.setup)
    v = np.array(_static(cols, P.lens_displacement, "Arrows2D:vectors"), dtype=np.float64)
    o = np.array(_static(cols, P.lens_displacement, "Arrows2D:origins"), dtype=np.float64)
    vm = np.array(_static(cols, P.lens_displacement_magnified, "Arrows2D:vectors"), dtype=np.float64)
    om = np.array(_static(cols, P.lens_displacement_magnified, "Arrows2D:origins"), dtype=np.float64)
    (label, *_) = _static(cols, P.lens_displacement_magnified, "Arrows2D:labels")
    x = float(label.split(":")[0][1:])
    longest = np.hypot(v[:, 0], v[:, 1]).max()
    step = ds.image_size[0] / viz.LENS_GRID_COLUMNS
    assert longest < 0.25 * step and 0.25 * step <= x * longest < 0.25 * step * 2.5 + 1e-9
    np.testing.assert_allclose(vm, x * v, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(om + vm, o + v, atol=1e-3)           # the same image pixels


def test_strong_lens_has_no_magnified_copy(lens_logged):
    ds, cal, store, cols = lens_logged
    assert viz.entity_paths(ds.setup).lens_displacement_magnified not in set(store.schema().entity_paths())


@pytest.fixture(scope="module", params=[Setup.EYE_IN_HAND, Setup.EYE_TO_HAND], ids=lambda s: s.value)
def board_logged(request, tmp_path_factory):
    from fg_handeye.solve.board_calibrate import calibrate_board
    from fg_handeye.sim.board import simulate_board

    tmp = tmp_path_factory.mktemp("board_" + request.param.value)
    ds, truth = simulate_board(setup=request.param, seed=2, n_stations=8, sigma_px=0.3)
    cal = calibrate_board(ds)
    rejected = list(cal.stations)
    k = int(ds.stations[1].corners[3, 0])
    rejected[1] = replace(rejected[1], rejected_corners=(k,))    # one corner marked as rejected
    cal = replace(cal, stations=tuple(rejected))
    p = _log(tmp, ds, cal)
    store = RrdReader(p).store()
    return ds, truth, cal, _columns(store)


def test_board_recording_shows_the_board_and_every_corner(board_logged):
    """A board calibration logs the board's pose and corners (not a point), and per station every
    observed corner beside its reprojection, within a few pixel sigmas of it."""
    ds, truth, cal, cols = board_logged
    P = viz.entity_paths(ds.setup)
    assert P.target in cols and P.target + "/corners" in cols and P.point not in cols
    (_, t), = _get(cols, P.target, "Transform3D:translation")
    t = np.asarray(t).reshape(3)
    np.testing.assert_allclose(t, cal.w_T_target[:3, 3], atol=1e-6)
    np.testing.assert_allclose(t, truth.w_T_target[:3, 3], atol=5e-3)   # the board where it is
    (_, pts), = _get(cols, P.target + "/corners", "Points3D:positions")
    ids = sorted({int(k) for st in ds.stations for k in st.corners[:, 0]})
    np.testing.assert_allclose(pts, ds.target.points_target(np.array(ids)), atol=1e-6)
    obs = _get(cols, P.image + "/observed", "Points2D:positions")
    rep = _get(cols, P.image + "/reprojected", "Points2D:positions")
    assert [i for i, _ in obs] == list(range(len(ds.stations))) == [i for i, _ in rep]
    for (i, o), (_, q) in zip(obs, rep):
        np.testing.assert_allclose(o, ds.stations[i].corners[:, 1:3], atol=1e-3)
        # the reprojections are the fit's: the RMS residual is the pixel noise (0.3 px), not more
        rms = float(np.sqrt(np.mean(np.sum((np.asarray(o) - np.asarray(q)) ** 2, axis=1)) / 2))
        assert rms < 0.45, (i, rms)
    radii = _get(cols, P.image + "/observed", "Points2D:radii")
    big = [r for r in radii[1][1] if r < -4.0]
    assert len(big) == 1         # the rejected corner is marked, the others not
