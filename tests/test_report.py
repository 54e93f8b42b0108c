"""report: the offline HTML uncertainty report, its numbers, and the weak-direction analysis."""

from __future__ import annotations

import html
import json
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from fg_handeye import calibrate, load_result, simulate  # noqa: E402
from fg_handeye.solve.options import Options  # noqa: E402
from fg_handeye.io.dataset import CameraPrior, Setup, Station  # noqa: E402
from fg_handeye.errors import InvalidInputError  # noqa: E402
from fg_handeye.core.geometry import inv_T, project_point  # noqa: E402
from fg_handeye.inspect.report import capture_diagnostics, median_depth, weak_directions, write_report

ROOT = Path(__file__).resolve().parents[1]
CHECKER = ROOT / "scripts" / "check_report_browser.py"


def _img_srcs(text: str) -> list[str]:
    return re.findall(r'<img[^>]*src="([^"]+)"', text)


@pytest.fixture(scope="module")
def scene():
    ds, _ = simulate(setup=Setup.EYE_IN_HAND, seed=5, n_translations=8, n_rotations=8, image_size=(800, 600))
    st = list(ds.stations)
    st[3] = replace(st[3], uv_px=None)           # skipped: no pixel
    ds = replace(ds, stations=tuple(st))
    cal = calibrate(ds, Options(distortion="none"))   # the pinhole report (the default carries a lens)
    flagged = list(cal.stations)
    flagged[6] = replace(flagged[6], outlier=True)
    return ds, replace(cal, stations=tuple(flagged))


@pytest.fixture(scope="module")
def report(scene, tmp_path_factory):
    ds, cal = scene
    out = tmp_path_factory.mktemp("rep") / "report"
    return write_report(cal, out, ds)


def test_files_exist_and_links_resolve(report):
    assert report.name == "index.html" and report.is_file()
    text = report.read_text(encoding="utf-8")
    srcs = _img_srcs(text)
    assert {"correlation.png", "residuals_scatter.png", "residuals_stations.png", "weak_directions.png",
            "coverage.png"} <= set(srcs)
    for s in srcs:
        assert "/" not in s and not s.startswith(("http:", "https:", "file:", "data:"))
        p = report.parent / s
        assert p.is_file() and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", s
    # offline: nothing external, no scripts, CSS inline
    assert "<script" not in text and "<link" not in text
    assert not re.search(r'(src|href)="(https?:)?//', text)
    # nothing left over from the atomic write
    assert [p.name for p in report.parent.parent.iterdir()] == ["report"]


def test_table_has_the_numbers(report, scene):
    ds, cal = scene
    text = report.read_text(encoding="utf-8")
    K = cal.intrinsics
    sd = np.sqrt(np.diag(cal.cov_intrinsics))
    for v in (K.fx, K.fy, K.cx, K.cy):
        assert f"<td>{v:.2f}</td>" in text
    assert f"<td>{sd[0]:.2f}</td>" in text
    lo, hi = K.fx - 1.959964 * sd[0], K.fx + 1.959964 * sd[0]
    assert f"[{lo:.2f}, {hi:.2f}]" in text
    for k in range(3):
        assert f"<td>{1e3 * cal.m_T_camera[k, 3]:.2f}</td>" in text
        assert f"<td>{1e3 * cal.w_p_point[k]:.2f}</td>" in text
    std_t = cal.std_translation_mm()
    assert f"<td>{std_t[2]:.2f}</td>" in text
    assert f"<td>{cal.std_rotation_deg()[0]:.3f}</td>" in text
    # the summary, the flagged stations, the closed form comparison
    assert cal.summary().splitlines()[2] in text.replace("&#x27;", "'")
    assert "<td>s003</td><td>skipped</td><td>no pixel</td>" in text
    assert "<td>s006</td><td>outlier</td>" in text
    assert "Closed form against the refinement" in text
    assert f"{cal.initial.intrinsics.fx:.2f}" in text
    assert "Capture geometry" in text


def test_rewrite_replaces_a_report_but_not_other_folders(scene, tmp_path):
    ds, cal = scene
    out = tmp_path / "r"
    write_report(cal, out)
    (out / "stale.png").write_bytes(b"x")
    p = write_report(cal, out)                    # replaces its own earlier report
    assert p.is_file() and not (out / "stale.png").exists()
    assert "coverage.png" not in _img_srcs(p.read_text())   # no dataset: no coverage plot
    other = tmp_path / "mine"
    other.mkdir()
    (other / "thesis.tex").write_text("keep me")
    with pytest.raises(InvalidInputError, match="not a report"):
        write_report(cal, other)
    assert (other / "thesis.tex").read_text() == "keep me"
    with pytest.raises(InvalidInputError, match="does not exist"):
        write_report(cal, tmp_path / "no" / "such")
    assert sorted(q.name for q in tmp_path.iterdir()) == ["mine", "r"]


def test_from_a_result_file_and_without_joint_covariance(scene, tmp_path):
    ds, cal = scene
    cal.save(tmp_path / "result.yaml")
    back = load_result(tmp_path / "result.yaml")
    assert back.covariance is not None
    p = write_report(back, tmp_path / "a", ds)
    assert f"{back.intrinsics.fx:.2f}" in p.read_text()
    p = write_report(replace(back, covariance=None), tmp_path / "b")
    assert "no joint covariance" in p.read_text()


def test_fixed_intrinsics(tmp_path):
    ds, truth = simulate(seed=8, n_translations=7, n_rotations=7, image_size=(640, 480))
    cal = calibrate(replace(ds, camera=CameraPrior(intrinsics=truth.intrinsics)))
    p = write_report(cal, tmp_path / "r", ds)
    assert "<td>fixed</td>" in p.read_text()
    assert all(not ({"fx", "fy", "cx", "cy", "skew"} & {n for n, _ in d.dominant})
               for d in weak_directions(cal))


def flat_scene(seed: int, setup: Setup, depth_frac: float = 0.01, n_t: int = 10, n_r: int = 10):
    """Translations in the image plane only (+-1 % of the distance along the view) and rotation
    stations all at the reference distance: the focal length cannot be told from the depth."""
    ds, truth = simulate(setup=setup, seed=seed, n_translations=n_t, n_rotations=n_r, sigma_px=0.5,
                         distance_m=0.6, image_size=(1280, 720))
    rng = np.random.default_rng(seed + 100)
    m_T_c, K, p = truth.m_T_camera, truth.intrinsics.vector(), truth.w_p_point
    b_T_f = truth.base_T_flange_reached
    w_T_c = (b_T_f if setup is Setup.EYE_IN_HAND else inv_T(b_T_f)) @ m_T_c
    c0 = w_T_c[0]
    d0 = np.linalg.norm(c0[:3, 3] - p)
    cams = [c0]
    for _ in range(n_t):
        T = c0.copy()
        T[:3, 3] += c0[:3, :3] @ (np.array([rng.uniform(-.15, .15), rng.uniform(-.1, .1),
                                            rng.uniform(-depth_frac, depth_frac)]) * d0)
        cams.append(T)
    for T in w_T_c[n_t + 1:]:
        T = T.copy()
        T[:3, 3] = p + (T[:3, 3] - p) * d0 / np.linalg.norm(T[:3, 3] - p)
        cams.append(T)
    w_T_m = np.stack(cams) @ inv_T(m_T_c)
    uv, _ = project_point(w_T_m, m_T_c, K, p)
    uv = uv + rng.normal(scale=0.5, size=uv.shape)
    b_T_f2 = w_T_m if setup is Setup.EYE_IN_HAND else inv_T(w_T_m)
    st = tuple(Station(id=f"s{i:03d}", base_T_flange=b_T_f2[i], uv_px=uv[i],
                       motion="translation" if i <= n_t else "rotation") for i in range(len(cams)))
    return replace(ds, stations=st)


@pytest.mark.parametrize("setup", [Setup.EYE_IN_HAND, Setup.EYE_TO_HAND], ids=lambda s: s.value)
def test_weak_direction_on_small_depth_variation(setup, tmp_path):
    ds = flat_scene(1, setup)
    cal = calibrate(ds)
    weakest = weak_directions(cal, depth_m=median_depth(cal, ds))[0]
    names = {n for n, _ in weakest.dominant}
    assert {"fx", "fy"} <= names and "tz" in names, weakest.dominant
    assert "focal length" in weakest.meaning and "viewing direction" in weakest.meaning
    assert any("along the viewing direction" in a for a in weakest.advice)
    diag = {q: (v, w) for q, v, w in capture_diagnostics(cal, ds)}
    assert diag["distance camera-point"][1] is not None          # flagged
    text = write_report(cal, tmp_path / "r", ds).read_text()
    assert "add translation stations along the viewing direction" in text
    assert "little depth variation" in text


def test_weak_direction_names_rotation_principal_point_coupling(scene):
    """The sample-like capture's weakest directions include the known rx-cy / ry-cx confound (METHOD.md)."""
    ds, cal = scene
    dirs = weak_directions(cal, depth_m=median_depth(cal, ds))
    pairs = [{n for n, _ in d.dominant} for d in dirs]
    assert any(({"rx", "cy"} <= s) or ({"ry", "cx"} <= s) for s in pairs), pairs
    assert all(d.sigma > 0 and np.isclose(np.linalg.norm(d.vector), 1.0) for d in dirs)
    assert dirs[0].sigma >= dirs[1].sigma >= dirs[2].sigma


@pytest.mark.skipif(not Path("/usr/bin/chromium").exists(),
                    reason="/usr/bin/chromium is absent (apt-get install -y chromium)")
def test_renders_in_headless_chromium(report, tmp_path):
    shot = tmp_path / "shot.png"
    cp = subprocess.run([sys.executable, str(CHECKER), str(report), "--screenshot", str(shot)],
                        capture_output=True, text=True, timeout=180)
    info = json.loads(cp.stdout.strip().splitlines()[-1])
    assert cp.returncode == 0 and info["ok"], info
    assert info["dom"]["images_ok"] == info["dom"]["images_total"] == len(_img_srcs(report.read_text()))
    assert shot.is_file() and not info["screenshot"]["blank"]
    # and it does notice a missing image
    broken = tmp_path / "broken"
    broken.mkdir()
    for f in report.parent.iterdir():
        if f.name != "weak_directions.png":
            (broken / f.name).write_bytes(f.read_bytes())
    cp = subprocess.run([sys.executable, str(CHECKER), str(broken / "index.html")],
                        capture_output=True, text=True, timeout=180)
    info = json.loads(cp.stdout.strip().splitlines()[-1])
    assert cp.returncode == 1 and info["dom"]["broken"] == ["weak_directions.png"]


# ---------------------------------------------------------------------- the lens section

LENS_TRUE = [-0.28, 0.19, 5e-4, -3e-4, 0.0]


@pytest.fixture(scope="module")
def lens_scene():
    """A capture through a plumb_bob lens, calibrated with k1 k2 estimated; one station flagged."""
    from fg_handeye.solve.pipeline import Options
    from fg_handeye.core.camera import make_lens

    ds, _ = simulate(seed=3, n_translations=15, n_rotations=15, sigma_px=0.5,
                     lens=make_lens("plumb_bob", LENS_TRUE), lens_in_file="none")
    cal = calibrate(ds, Options(distortion="k1k2"))
    st = list(cal.stations)
    st[4] = replace(st[4], outlier=True, used=False, note="flagged by the test")
    return ds, replace(cal, stations=tuple(st))


@pytest.fixture(scope="module")
def lens_report(lens_scene, tmp_path_factory):
    ds, cal = lens_scene
    return write_report(cal, tmp_path_factory.mktemp("lens") / "report", ds)


def _lens_section(text: str) -> str:
    return text.split("<h2>Lens</h2>", 1)[1].split("<h2>", 1)[0]


def test_lens_section_lists_the_coefficients(lens_report, lens_scene):
    ds, cal = lens_scene
    text = lens_report.read_text(encoding="utf-8")
    sec = _lens_section(text)
    assert cal.lens is not None and list(cal.lens_estimated) == [True, True, False, False, False]
    sd = cal.std_lens()
    assert len(sd) == 2 and np.all(sd > 0)
    for k, name in enumerate(("k1", "k2")):
        v = cal.lens.coefficients[k]
        assert f"<td>{name}</td><td>{v:+.6f}</td><td>{sd[k]:.6f}</td>" in sec
        assert f"[{v - 1.959964 * sd[k]:+.6f}, {v + 1.959964 * sd[k]:+.6f}]" in sec
    for name in ("p1", "p2", "k3"):
        assert re.search(rf"<td>{name}</td><td>[+-]0\.000000</td><td>held</td>", sec), name
    assert "<b>plumb_bob</b>" in sec and "estimating k1 k2 (--distortion k1k2)" in sec
    assert "lens.png" in _img_srcs(sec)
    png = lens_report.parent / "lens.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the estimates table lists them too, with their 1 sigma
    est = text.split("<h2>Estimates</h2>", 1)[1].split("<h2>", 1)[0]
    assert f"<td>lens k2 (plumb_bob)</td><td>-</td><td>{cal.lens.coefficients[1]:+.6f}</td><td>{sd[1]:.6f}</td>" in est
    assert "<td>lens k3 (plumb_bob)</td><td>-</td><td>+0.000000</td><td>held</td>" in est
    # the correlation matrix names the lens coefficients in its order note
    assert "k1 k2 p1 p2 k3 (the lens)" in text or "k1 k2 p1 p2 (the lens)" in text


def test_lens_displacement_is_the_projection_with_minus_without(lens_scene, tmp_path):
    from fg_handeye.core.camera import project
    from fg_handeye.inspect.lens import lens_diagonal, lens_displacement

    ds, cal = lens_scene
    rng = np.random.default_rng(0)
    w, h = ds.image_size
    uv = rng.uniform([0, 0], [w - 1, h - 1], size=(200, 2))
    ideal, d = lens_displacement(cal, uv)
    K5 = cal.intrinsics.vector()
    rays = np.linalg.solve(cal.intrinsics.K(), np.c_[ideal, np.ones(len(ideal))].T).T
    np.testing.assert_allclose(project(rays, K5, None), ideal, atol=1e-9)
    np.testing.assert_allclose(project(rays, K5, cal.lens) - project(rays, K5, None), d, atol=1e-6)
    assert np.hypot(d[:, 0], d[:, 1]).max() > 20        # a real lens: tens of px at the edges
    # the 1 sigma on the diagonal: J C J^T with J by central differences of the projection
    pts = lens_diagonal(cal, ds.image_size)
    assert [round(100 * p.radius_px / pts[-1].radius_px) for p in pts] == [25, 50, 75, 100]
    est = np.flatnonzero(cal.lens_estimated)
    for p in pts:
        ray = np.linalg.solve(cal.intrinsics.K(), np.r_[p.uv_ideal_px, 1.0])
        J = np.zeros((2, len(est)))
        for j, k in enumerate(est):
            c = cal.lens.coefficients.copy()
            step = 1e-6
            c[k] += step
            hi = project(ray, K5, replace(cal.lens, coefficients=c))[0]
            c[k] -= 2 * step
            lo = project(ray, K5, replace(cal.lens, coefficients=c))[0]
            J[:, j] = (hi - lo) / (2 * step)
        np.testing.assert_allclose(p.cov_px2, J @ cal.cov_lens @ J.T, rtol=1e-5, atol=1e-12)
        np.testing.assert_allclose(p.uv_px - p.uv_ideal_px, p.displacement_px, atol=1e-12)
    # the table on the page shows these numbers
    sec = _lens_section(write_report(cal, tmp_path / "r", ds).read_text())
    for p in pts:
        assert f"<td>{np.hypot(*p.displacement_px):.2f}</td><td>{p.sigma_along_px:.2f}</td>" in sec


def test_pinhole_report_says_so(report, scene):
    ds, cal = scene
    assert cal.lens is None and cal.lens_choice
    sec = _lens_section(report.read_text(encoding="utf-8"))
    assert "The ideal pinhole was used (no lens distortion)" in sec
    assert html.escape(cal.lens_choice.removeprefix("lens model: ")) in sec
    assert "(--distortion none)" in sec
    assert not (report.parent / "lens.png").exists() and "lens.png" not in _img_srcs(sec)
    assert "<td>lens k1" not in report.read_text(encoding="utf-8")


def test_lens_report_from_a_result_file(lens_scene, tmp_path):
    ds, cal = lens_scene
    cal.save(tmp_path / "result.yaml")
    back = load_result(tmp_path / "result.yaml")
    assert back.lens == cal.lens and back.lens_choice == cal.lens_choice
    from fg_handeye import cli

    assert cli.main(["report", str(tmp_path / "result.yaml"), "--dataset", str(_saved(ds, tmp_path)),
                     "-o", str(tmp_path / "a")]) == 0
    a = _lens_section((tmp_path / "a" / "index.html").read_text())
    b = _lens_section(write_report(cal, tmp_path / "b", ds).read_text())
    assert a == b                                     # the same section as straight from calibrate
    assert (tmp_path / "a" / "lens.png").is_file()
    # without the dataset: still a lens section, the image size taken from the principal point
    c = _lens_section(write_report(back, tmp_path / "c").read_text())
    assert "<td>k1</td>" in c and "No dataset was given" in c and (tmp_path / "c" / "lens.png").is_file()
    # a pinhole result read back says it is one
    ds0, _ = simulate(seed=5, n_translations=6, n_rotations=6)
    cal0 = calibrate(ds0, Options(distortion="none"))
    cal0.save(tmp_path / "r0.yaml")
    d = _lens_section(write_report(load_result(tmp_path / "r0.yaml"), tmp_path / "d").read_text())
    assert "The ideal pinhole was used" in d and "--distortion none" in d


def _saved(ds, folder: Path) -> Path:
    from fg_handeye.io.dataset import save_dataset

    p = folder / "dataset.yaml"
    save_dataset(ds, p)
    return p


def test_closed_form_note_only_for_a_lens_found_by_the_calibration(lens_report, report):
    assert "The closed form has no lens" in lens_report.read_text(encoding="utf-8")
    assert "The closed form has no lens" not in report.read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def board_report(tmp_path_factory):
    from fg_handeye.solve.board_calibrate import calibrate_board
    from fg_handeye.sim.board import simulate_board

    ds, truth = simulate_board(setup=Setup.EYE_IN_HAND, seed=4, n_stations=9, sigma_px=0.4)
    cal = calibrate_board(ds)
    out = tmp_path_factory.mktemp("board") / "report"
    return ds, truth, cal, write_report(cal, out, ds)


def test_board_report_names_the_board_not_a_point(board_report):
    """A board's report gives the board pose's rows (translation in base with its 1 sigma, the
    rotation), says what the last block of the correlations is, and counts its stations."""
    ds, truth, cal, path = board_report
    text = path.read_text(encoding="utf-8")
    assert "the board pose base_T_target" in text and "the point in base" not in text
    assert "point x (in base)" not in text and "trx try trz ttx tty ttz (the board pose" in text
    sd = cal.std_target_translation_mm()
    R = cal.w_T_target[:3, :3]
    np.testing.assert_allclose(sd, 1e3 * np.sqrt(np.diag(R @ cal.cov_w_T_target[3:, 3:] @ R.T)))
    for k, ax in enumerate("xyz"):
        row = re.search(rf"board translation {ax} \(base_T_target, in base\)</td><td>mm</td><td>([-0-9.]+)</td>"
                        rf"<td>([0-9.]+)</td>", text)
        assert row, ax
        assert float(row.group(1)) == pytest.approx(1e3 * cal.w_T_target[k, 3], abs=0.01)
        assert float(row.group(2)) == pytest.approx(sd[k], abs=0.01)
        # the truth inside 4 sigma of the estimate, axis by axis
        assert abs(1e3 * (cal.w_T_target[k, 3] - truth.w_T_target[k, 3])) < 4 * sd[k] + 1e-3
    diag = {q: (v, w) for q, v, w in capture_diagnostics(cal, ds)}
    assert diag["stations used"][0] == "9 of 9"
    assert "image area covered by the corners" in diag and "distance camera-board origin" in diag
    assert "residuals_scatter.png" not in _img_srcs(text)          # a board station's residual is an RMS
    assert {"coverage.png", "residuals_stations.png"} <= set(_img_srcs(text))


def test_board_result_file_keeps_the_board_and_robot_noise(board_report, tmp_path):
    ds, _, cal, _ = board_report
    cal = replace(cal, robot_sigma_estimated=(np.radians(0.02), 3e-4))
    cal.save(tmp_path / "r.yaml")
    back = load_result(tmp_path / "r.yaml")
    np.testing.assert_allclose(back.w_T_target, cal.w_T_target, atol=1e-12)
    np.testing.assert_allclose(back.robot_sigma_estimated, cal.robot_sigma_estimated, rtol=1e-12)
    assert back.target_frame == "base_T_target"
    s = back.summary()
    assert "board base_T_target (1 sigma):" in s and "point in base" not in s and "robot noise" in s
