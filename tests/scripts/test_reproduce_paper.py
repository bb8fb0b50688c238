"""The paper figures: PNG and PDF, the band is the filter's 2 sigma, angles from the COI, truth at the end."""

from __future__ import annotations


import numpy as np
import pytest

from psdse_gym.dynamics.state import angle_slice, speed_slice
from psdse_gym.envs.engine import EpisodeEngine
from script_helpers import load_script

ENV = "psdse_gym/WSCC9-Paper-v1"
#: A short paper episode: the fault at 1 s and its clearing are inside it.
TINY = {"episode_length_s": 1.5}
SEED = 3
#: PNG resolution in the tests (the file is the point, not its sharpness), dots per inch.
TEST_DPI = 30
#: Plotted data against the arrays they came from (float64 all along).
PLOT_RTOL = 1e-12


@pytest.fixture(scope="module")
def paper():
    return load_script("reproduce_paper")


@pytest.fixture(scope="module")
def run(paper, tmp_path_factory):
    """One tiny EKF episode run through the script, with what the env told and when."""
    events: list[tuple[str, object]] = []
    score, episode_info, plot = EpisodeEngine.score, EpisodeEngine.episode_info, paper.plot_episode

    def spy_score(self, actions, rows):
        reward, info = score(self, actions, rows)
        events.append(("step", set(info)))
        return reward, info

    def spy_episode_info(self, rows):
        info = episode_info(self, rows)
        events.append(("end", info["true_states"].copy()))
        return info

    def spy_plot(*args, **kwargs):
        events.append(("plot", np.array(args[4])))  # the truths it draws
        return plot(*args, **kwargs)

    out = tmp_path_factory.mktemp("paper")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(EpisodeEngine, "score", spy_score)
        mp.setattr(EpisodeEngine, "episode_info", spy_episode_info)
        mp.setattr(paper, "plot_episode", spy_plot)
        mp.setattr(paper, "PNG_DPI", TEST_DPI)
        result, paths = paper.reproduce(ENV, ["ekf"], episodes=1, seed=SEED, figure_episodes=1, out=out,
                                        env_kwargs=dict(TINY))
    return {"result": result, "paths": paths, "out": out, "events": events}


def figure_of(paper, result, quantity):
    """The returned Figure of the run's episode, with the inputs it was drawn from."""
    import gymnasium as gym

    env = gym.make(ENV, **TINY)
    case, dt_s = env.unwrapped.config.case, env.unwrapped.config.pmu.report_interval_s
    env.close()
    traj = result.trajectories["ekf"]
    t_s = np.arange(traj["truths"].shape[1]) * dt_s
    m = paper.inertias(case)
    fig = paper.plot_episode("WSCC9", quantity, "ekf", t_s, traj["truths"][0], traj["estimates"][0],
                             traj["variances"][0], m, paper.machine_labels(case), traj["phases"][0])
    return fig, traj, m, case.n_machines


def panels(fig, n):
    """The overview axes and the n error panels (by their machine titles)."""
    top, bottom = fig.subfigs
    (overview,) = top.axes
    errors = [ax for ax in bottom.axes if ax.get_title(loc="left")]
    assert len(errors) == n
    return overview, errors


def test_two_figures_per_filter_as_png_and_pdf(run):
    names = sorted(p.name for p in run["paths"])
    stems = [f"WSCC9-Paper-v1-ekf-seed{SEED}-{q}" for q in ("angle", "speed")]
    assert names == sorted(f"{s}.{fmt}" for s in stems for fmt in ("png", "pdf"))
    for path in run["paths"]:
        data = path.read_bytes()
        assert data.startswith(b"\x89PNG" if path.suffix == ".png" else b"%PDF")
        if path.suffix == ".pdf":
            assert b"/FontFile2" in data and b"/Type3" not in data  # TrueType fonts embedded, no Type 3
    assert not [p for p in run["out"].iterdir() if p not in run["paths"]]  # no temporary left behind


def test_the_truth_is_told_only_at_the_episodes_end_and_that_is_what_is_drawn(run):
    kinds = [kind for kind, _ in run["events"]]
    steps = [keys for kind, keys in run["events"] if kind == "step"]
    assert steps and all(not any("true" in key for key in keys) for keys in steps)  # no truth in step info
    assert kinds.count("end") == 1
    end = kinds.index("end")
    assert "plot" not in kinds[:end] and "step" not in kinds[end + 1 :]
    told = run["events"][end][1][0]
    drawn = [data for kind, data in run["events"] if kind == "plot"]
    assert len(drawn) == 2
    for truths in drawn:
        np.testing.assert_array_equal(truths, told)


@pytest.mark.parametrize("quantity", ["angle", "speed"])
def test_the_band_is_two_sigma_of_the_reported_covariance(paper, run, quantity):
    fig, traj, _, n = figure_of(paper, run["result"], quantity)
    _, errors = panels(fig, n)
    part = angle_slice(n) if quantity == "angle" else speed_slice(n)
    to_unit = np.rad2deg(1.0) if quantity == "angle" else 1.0
    label = fig.subfigs[1].get_supylabel()
    prefix = label[label.index("(") + 1 : label.index(paper.QUANTITIES[quantity][2])]
    factor = dict((symbol, f) for f, symbol in paper.PREFIXES)[prefix]
    sigma = np.sqrt(traj["variances"][0][:, part]) * to_unit / factor
    assert np.all(np.isfinite(sigma))
    from matplotlib.collections import PolyCollection

    for i, ax in enumerate(errors):
        (band,) = [c for c in ax.collections if isinstance(c, PolyCollection)]
        vertices = band.get_paths()[0].vertices
        t_s = ax.lines[0].get_xdata()  # the error curve's report times
        # Its edges at each report are -2 sigma and +2 sigma there.
        top = {round(x, 9): y for x, y in vertices if y >= 0}
        bottom = {round(x, 9): y for x, y in vertices if y <= 0}
        np.testing.assert_allclose([top[round(t, 9)] for t in t_s], 2 * sigma[:, i], rtol=PLOT_RTOL)
        np.testing.assert_allclose([bottom[round(t, 9)] for t in t_s], -2 * sigma[:, i], rtol=PLOT_RTOL)


def test_no_band_without_a_covariance(paper, run):
    fig, traj, m, n = figure_of(paper, run["result"], "angle")
    t_s = np.arange(traj["truths"].shape[1], dtype=float)
    fig = paper.plot_episode("WSCC9", "angle", "frozen", t_s, traj["truths"][0], traj["estimates"][0],
                             np.full_like(traj["variances"][0], np.nan), m, [f"G{i + 1}" for i in range(n)])
    _, errors = panels(fig, n)
    assert all(not ax.collections for ax in errors)


def test_the_angle_overview_is_relative_to_the_centre_of_inertia(paper, run):
    fig, traj, m, n = figure_of(paper, run["result"], "angle")
    overview, _ = panels(fig, n)
    curves = [line for line in overview.lines if len(line.get_xdata()) == traj["truths"].shape[1]]
    assert len(curves) == 2 * n  # actual and estimate of every machine
    actual = np.stack([line.get_ydata() for line in curves[0::2]], axis=-1)
    estimate = np.stack([line.get_ydata() for line in curves[1::2]], axis=-1)
    for angles in (actual, estimate):
        np.testing.assert_allclose(angles @ m / m.sum(), 0.0, atol=1e-9)
    delta_deg = np.rad2deg(traj["truths"][0][:, angle_slice(n)])
    np.testing.assert_allclose(actual - actual[:, :1], delta_deg - delta_deg[:, :1], rtol=1e-9, atol=1e-9)
