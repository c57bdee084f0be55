"""Smoke tests of the benchmarks (``benchmarks/``: speed, robustness) and the studies (``studies/<topic>/``):
each script runs tiny (``--quick``) as a subprocess and ends with one JSON line holding its headline keys."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT_DIRS = [REPO / "benchmarks", *sorted(p for p in (REPO / "studies").iterdir() if p.is_dir())]


def _script(name: str) -> Path:
    """Where the script ``name`` lives: ``benchmarks/`` or one of ``studies/<topic>/``."""
    found = [d / name for d in SCRIPT_DIRS if (d / name).is_file()]
    assert len(found) == 1, f"{name}: found {found}"
    return found[0]


def _add_script_dirs() -> None:
    """Make the scripts importable as modules (their shared helpers live in ``benchmarks/_common.py``)."""
    for d in SCRIPT_DIRS:
        if str(d) not in sys.path:
            sys.path.insert(0, str(d))


# Generous limits: they catch a hang, not slowness. The first benchmark of a fresh clone compiles the
# numba kernels (~10 s on the machines of 12-15, over 100 s on a slow, loaded one).
def _run(script: str, *args: str, timeout: float = 280.0, quick: bool = True) -> dict:
    """Run the benchmark or study ``script`` (with ``--quick`` unless told not to); its last stdout line's JSON."""
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, str(_script(script)), *(["--quick"] if quick else []), *args],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{script} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    lines = [line for line in proc.stdout.splitlines() if line.strip()]
    assert lines, f"{script} printed nothing"
    return json.loads(lines[-1])  # strict JSON: NaN/inf never appear


@pytest.mark.timeout(300)
def test_fidelity_quick(tmp_path):
    result = _run("fidelity.py", "--out", str(tmp_path))
    assert result["benchmark"] == "fidelity" and result["quick"] is True
    for key in ("baselines", "void", "cone", "ambiguity", "machine", "wall_s"):
        assert key in result, key
    for policy in ("geom_greedy", "open_loop"):
        for case in ("case1", "case2", "case3"):
            s = result["baselines"][policy][case]
            assert set(s) >= {"eta", "t_f", "G", "hist", "counts"}
            assert len(s["hist"]) == 5 and abs(sum(s["hist"]) - 1.0) < 1e-9
            assert 0.0 <= s["eta"] <= 1.0
    void = result["void"]
    assert len(void["weak_share"]) == len(void["etas"])
    assert void["settle_broken"] == [0] * len(void["etas"]), "pre-peeled states must hold still"
    assert set(result["cone"]) == {"flat", "cylinder_r0.9"}
    assert result["ambiguity"]["peel_median_N"] is not None
    for name in ("baselines.png", "void_map.png", "cone.png", "fidelity.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    details = json.loads((tmp_path / "fidelity.json").read_text())
    assert len(details["details"]["baselines"]["episodes"]) == 6


@pytest.mark.timeout(300)
@pytest.mark.parametrize("policy", ["random", "geom_greedy"])
def test_sim_speed_quick_times_whole_episodes(policy):
    """With a 4-action time limit and 10 timed actions, episodes end inside the timed span, so the
    benchmark must report measured episodes (reset to last step), not the computed estimate."""
    result = _run("sim_speed.py", "--policy", policy, "--actions", "10", "--max-actions", "4")
    assert result["benchmark"] == "sim_speed"
    case = result["cases"]["case1"]
    for key in ("load_s", "reset_s", "action_ms", "episode_s_computed", "mj_step_us", "mujoco_steps_per_action",
                "strip_solves_per_action", "strip_solve_ms"):
        assert key in case, key
    # "an action costs milliseconds on one CPU core" (README): a few ms on a quiet core, tens on a loaded
    # one; 100 ms would be a regression of the solver's order
    assert 0 < case["action_ms"] < 100 and 0 < case["mj_step_us"] < 1000
    assert case["max_actions"] == 4 and case["episodes_measured"] >= 2
    assert 1 <= case["episode_measured_actions"] <= 4
    # a measured episode holds its reset and at least one full-cost action
    assert case["episode_measured_max_s"] >= case["episode_measured_s"] > case["reset_s"]


@pytest.mark.timeout(300)
def test_strip_step_parts_times_each_part_at_the_states_of_a_real_peel():
    """The strip-step breakdown records a whole GeomGreedy peel's strip states and times every part
    of a step at a few of them: both confirmation rules, one solve, the two triangular solves."""
    result = _run("strip_step_parts.py", "--every", "400", "--repeats", "3", quick=False)
    assert result["benchmark"] == "strip_step_parts" and result["case"] == 2
    assert result["strip_steps"] > 900  # a whole peel: 15 strip steps per action
    assert result["timed_states"] == len(range(200, result["strip_steps"], 400))
    median = result["median"]
    assert 0 < median["dofs"] <= 648  # the peeled part plus the 12-column window, at most the strip
    for key in ("full_rule_us", "chord_rule_us", "one_solve_us", "banded_solve_us", "banded_solve6_us"):
        assert 0 < median[key] < 1e5, key


@pytest.mark.timeout(300)
def test_decision_parts_splits_a_decision_into_simulator_policy_and_the_rest():
    """The decision breakdown evaluates the shipped agent and splits each decision's time into the
    simulator's step, the policy's forward pass and the rest, which add up to the whole."""
    result = _run("decision_parts.py", "--episodes", "2", quick=False)
    assert result["benchmark"] == "decision_parts" and result["episodes"] == 2
    assert result["decisions"] >= 2
    per = result["per_decision"]
    assert per["physics_ms"] > 0 and per["policy_ms"] > 0 and per["rest_ms"] > 0
    assert per["physics_ms"] + per["policy_ms"] + per["rest_ms"] == pytest.approx(per["decision_ms"])
    assert result["decisions_per_s"] == pytest.approx(1e3 / per["decision_ms"])


@pytest.mark.timeout(660)
@pytest.mark.skipif(not (REPO / ".git").exists(), reason="needs the project's git checkout")
def test_speed_side_by_side_runs_both_trees_and_cleans_up(tmp_path):
    """The side-by-side benchmark times sim_speed in a temporary worktree of the base revision and in
    this tree, alternating, keeps each run's output and removes the worktree afterwards."""
    def worktrees():
        out = subprocess.run(["git", "worktree", "list", "--porcelain"], cwd=REPO, capture_output=True, text=True,
                             check=True).stdout
        return {line.split(" ", 1)[1] for line in out.splitlines() if line.startswith("worktree ")}

    before = worktrees()
    result = _run("speed_side_by_side.py", "--base", "HEAD", "--runs", "1", "--policy", "random",
                  "--out-dir", str(tmp_path), "--prefix", "t", timeout=600)
    assert result["benchmark"] == "speed_side_by_side" and result["runs"] == 1
    assert result["base_commit"] == result["head_commit"]
    for label in ("base", "head"):
        assert len(result["per_run_action_ms"][label]) == 1
        assert result["per_run_action_ms"][label][0]["case1"] > 0
        assert (tmp_path / f"t_{label}_1.txt").read_text().count("== case 1") == 1
    case = result["cases"]["case1"]
    assert 1 / 3 < case["ratio"] < 3  # base and head are the same revision here: alike, whatever the load
    assert worktrees() == before  # the base tree is gone


@pytest.mark.timeout(300)
def test_peel_test_quick(tmp_path):
    result = _run("peel_test.py", "--out", str(tmp_path))
    assert result["benchmark"] == "peel_test"
    for key in ("angles_deg", "mean_force_N", "peak_force_N", "kendall_F90_N", "lift_success", "lift_peak_N",
                "hold_N"):
        assert key in result, key
    # the quick 4-primitive pull at 90 degrees against the committed full peel test (results/mechanics):
    # its steady force within 10 % of the full run's F90 (25.3 N; the quick one measured 26.7 N), the
    # hold on unbreakable hooks the same, and the blind lift short of peeling
    committed = json.loads((REPO / "results" / "mechanics" / "peel_test.json").read_text())
    assert result["angles_deg"] == [90.0]
    assert result["mean_force_N"][0] == pytest.approx(committed["kendall_F90_N"], rel=0.10)
    assert result["hold_N"] == pytest.approx(committed["hold_N"], rel=0.01)
    assert result["lift_success"] is False and result["lift_peak_N"] < result["hold_N"]
    assert (tmp_path / "peel_test.png").stat().st_size > 0


@pytest.mark.timeout(330)
def test_blind_policies_quick(tmp_path):
    result = _run("blind_policies.py", "--out", str(tmp_path), timeout=310.0)
    assert result["benchmark"] == "blind_policies"
    assert set(result["lift"]) == {"case1", "case2", "case3"}
    assert len(result["directions"]) == 2 and set(result["directions_best"]) == {"case2", "case3"}
    details = json.loads((tmp_path / "blind_policies.json").read_text())
    assert len(details["episodes"]) == 3 + 2 * 2


def test_hemisphere_directions_cover_the_upper_hemisphere_evenly():
    _add_script_dirs()
    from blind_policies import hemisphere_directions

    d = hemisphere_directions(26)
    assert d.shape == (26, 3) and (d[:, 2] > 0).all()
    assert abs(np.linalg.norm(d, axis=1) - 1).max() < 1e-12
    assert abs(d[:, 2].mean() - 0.5) < 1e-12  # uniform in z: equal areas
    assert np.linalg.norm(d[:, :2].mean(0)) < 0.1  # no azimuth favoured


@pytest.mark.timeout(420)
def test_soak_samples_memory_and_throughput(tmp_path):
    """The soak benchmark on the fake environment for a few samples: RSS of the main process and its
    collector worker, decisions growing, and the run stopped by SIGINT with its final checkpoint.

    It stops on a decision count, not on the clock: on a slow or loaded machine a 30-second run was
    still starting its collector worker when the SIGINT came (exit -9 after the grace period)."""
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=os.pathsep.join([str(REPO / "tests"), str(REPO)]))
    proc = subprocess.run(
        [sys.executable, str(_script("soak.py")), "--minutes", "5", "--frames", "200",
         "--interval", "3", "--settle-minutes", "0.02", "--run-dir", str(tmp_path / "run"),
         "--out", str(tmp_path / "soak.json"),
         "--", "env_factory=app_fakes:fake_load", "+env.task_kwargs.time_limit=12", "env.norm_steps=10",
         "train.frames_per_batch=10", "train.learning_starts=10", "train.updates_per_batch=1",
         "replay.batch_size=4", "eval.episodes=1", "eval.every_frames=100000",
         "train.total_frames=100000"],  # the run's own budget past the soak's 200: the soak stops it
        cwd=REPO, env=env, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["exit_status"] == 130, proc.stdout[-3000:]  # stopped by SIGINT, final checkpoint written
    samples = json.loads((tmp_path / "soak.json").read_text())["samples"]
    decisions = [s["decisions"] for s in samples]
    assert len(samples) >= 3 and decisions == sorted(decisions) and decisions[-1] >= 200
    assert samples[-1]["rss_main_mb"] > 50 and samples[-1]["children"] >= 1
    assert samples[-1]["rss_children_mb"] > 50  # the collector worker is measured too
    assert result["decisions_per_s"]["median"] > 0 and result["rss_growth_after_settle_pct"] is not None
    assert (tmp_path / "run" / "checkpoints" / "LATEST").is_file()
    # the commit and date recorded are those of the start (the code the run imported), not of the end
    assert result["machine"]["date_utc"] < result["ended_utc"]


@pytest.mark.timeout(240)
def test_collection_measures_update_rate():
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, str(_script("collection.py")), "--fake", "--repeats", "1",
                           "--workers", "1", "--steps", "50", "--decisions", "20", "--updates", "2"],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=230)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["update_steps_per_s"] > 0 and result["decisions_per_s_w1"] > 0


@pytest.mark.timeout(120)
def test_tactile_rule_runs(tmp_path):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, str(_script("tactile_rule.py")), "--episodes", "1",
                           "--cases", "1", "--workers", "1", "--out", str(tmp_path / "r.json")],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=110)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    # the same episode as the committed run (case 1, geometry 0): the rule and the simulator unchanged
    committed = json.loads((REPO / "results" / "mechanics" / "tactile_rule.json").read_text())["episodes"][0]
    assert (committed["case"], committed["index"]) == (1, 0)
    written = json.loads((tmp_path / "r.json").read_text())["episodes"]
    assert written == [committed], (written, committed)
    assert result["cases"]["case1"]["outcomes"] == {committed["outcome"]: 1}


def _peel_test_module():
    _add_script_dirs()
    try:
        import peel_test
    finally:
        sys.path.pop(0)
    return peel_test


@pytest.mark.timeout(120)
def test_a_low_angle_peel_in_the_clamp_costs_several_times_f90_and_does_not_diverge():
    """The peel test's 30-degree peel (a pre-peeled leader, the strip's end in a clamp, a crosshead
    that does not stall) peels the whole strip at several times the 90-degree force, as Kendall's law
    says; the flap it actually holds is reported, and lags the commanded 30 degrees. (Started on an
    unpeeled strip with the task's 300 N servos, the first columns' shear load stalls the gripper and
    its release snaps the stiff strip: flagged as diverged.)"""
    peel_test = _peel_test_module()
    clamp = dict(grip_force=400.0, gripper_force_limit=3000.0)
    low, right = (peel_test.steady_peel(theta, 0.015, 105, 300, (0.2, 0.8), leader=0.1, **clamp)
                  for theta in (30.0, 90.0))
    assert low["outcome"] == right["outcome"] == "success"
    assert low["mean_force_N"] >= 3.0 * right["mean_force_N"]
    assert 15.0 < low["flap_angle_deg"] < 30.0 and 85.0 < right["flap_angle_deg"] < 92.0


@pytest.mark.timeout(240)
def test_the_peel_force_falls_from_90_to_180_degrees_with_the_fold_rule():
    """Kendall: a flap folded back over the attached part peels cheapest, F(90) > F(120) > F(150) >
    F(180). The membrane alone loads the front's hooks in shear at 180 degrees and gets it backwards;
    the fold rule (``hook_fold_opening``, the default) opens them in peel."""
    peel_test = _peel_test_module()
    clamp = dict(grip_force=400.0, gripper_force_limit=3000.0)

    def mean_force(theta, **model):
        run = peel_test.steady_peel(theta, 0.015, 105, 300, (0.2, 0.8), leader=0.1, **clamp, **model)
        assert run["outcome"] == "success"
        return run["mean_force_N"]

    forces = [mean_force(theta) for theta in (90.0, 120.0, 150.0, 180.0)]
    assert all(a > b for a, b in zip(forces, forces[1:])), forces
    assert forces[-1] < 0.6 * forces[0]  # Kendall: F(180) = F(90) / 2 for an inextensible strip
    membrane = mean_force(180.0, hook_fold_opening=False)
    assert membrane > forces[0]  # in shear the folded peel costs more than a 90-degree one
    assert mean_force(90.0, hook_fold_opening=False) == forces[0]  # up to 90 degrees the rule never acts


@pytest.mark.timeout(300)
def test_fidelity_records_the_parameters_in_effect(tmp_path):
    """``--set`` overrides appear in the JSON's ``params`` record, not only the dataclass defaults."""
    result = _run("fidelity.py", "--out", str(tmp_path), "--only", "ambiguity",
                  "--set", "grip_force=110", "--set", "max_actions=60")
    assert result["overrides"] == {"grip_force": 110, "max_actions": 60}
    assert result["params"]["model"]["grip_force"] == 110 and result["params"]["task"]["max_actions"] == 60


def test_open_loop_cone_redraws_the_directions_the_evaluation_followed(monkeypatch):
    """``open_loop_cone.episode_direction`` must give the direction each evaluation episode really
    followed: recorded from the policy itself during ``run_baseline_episodes`` on the real simulator."""
    _add_script_dirs()
    from open_loop_cone import episode_direction, strip_angles

    from velcro_rl.baselines import OpenLoop
    from velcro_rl.envs import load, test_set
    from velcro_rl.evaluation.rollouts import run_baseline_episodes

    followed = []
    original = OpenLoop.__call__

    def recording(self, timestep):
        action = original(self, timestep)
        if timestep.first():
            followed.append(self.direction.copy())
        return action

    monkeypatch.setattr(OpenLoop, "__call__", recording)
    run_baseline_episodes("open_loop", test_set(2)[:2], load, seed=7, task_kwargs={"max_actions": 1})
    assert len(followed) == 2
    for j, direction in enumerate(followed):
        np.testing.assert_allclose(direction, episode_direction(7 + j))
    # a pull straight off a level strip: alpha 0; along it toward the attached part: alpha 90, azimuth 0
    flat = {"kind": "flat", "offset": [0, 0, 0], "euler": [0, 0, 0], "radius": 1.0}
    assert strip_angles(np.array([0.0, 0.0, 1.0]), flat)[0] < 1e-6
    alpha, azimuth = strip_angles(np.array([1.0, 0.0, 0.0]), flat)
    assert abs(alpha - 90) < 1e-6 and abs(azimuth) < 1e-6


def test_open_loop_law_quick(tmp_path):
    """The peel law's verdicts on the committed blind episodes, and its expected rates per hold."""
    result = _run("open_loop_law.py", "--out", str(tmp_path / "law.json"))
    law = result["law"]
    assert law["c"] == pytest.approx((law["F90_N"] / (2 * law["hold_N"])) ** 0.5)
    assert law["level_open_loop"] == pytest.approx((1 - law["c"]) / 2)
    for name in ("open_loop_case1", "open_loop_case2", "lift_case2", "fixed_directions_case2"):
        entry = result["episodes"][name]["all"]
        assert entry["episodes"] == 10 and entry["finite"]["agreement"] >= 0.8, (name, entry)
    holds = result["expected"]["case2"]["holds"]
    for reading in ("steady", "finite"):
        rates = [holds[h]["open_loop"][reading] for h in sorted(holds, key=float)]
        assert rates == sorted(rates)  # a stronger pinch widens the cone


def test_symmetry_cost_times_both_networks():
    """benchmarks/symmetry_cost.py runs and reports both networks' update and act times."""
    out = _run("symmetry_cost.py", "--repeats", "1", "--batch", "4", quick=False)
    for key in ("update_ms_none", "update_ms_c4", "act_ms_none", "act_ms_c4"):
        assert out[key] > 0
    assert out["update_ms_c4"] > 1.5 * out["update_ms_none"]  # four turned copies cost more than one


def test_learner_update_compares_the_tactile_groupings():
    """benchmarks/learner_update.py times both groupings of the tactile rows on the same slices and
    finds the same features with either (the grouping is for speed only)."""
    out = _run("learner_update.py", "--repeats", "1", "--batch", "4", quick=False)
    for key in ("update_cpu_ms_exact", "update_cpu_ms_buckets", "update_wall_ms_exact", "update_wall_ms_buckets"):
        assert out[key] > 0
    assert sum(out["primitives_drawn"]) == 4 * out["slice_len"]
    assert out["max_feature_difference"] < 1e-5


def test_touch_summary_pairs_runs_and_reads_their_overrides(tmp_path):
    """studies/touch/touch_summary.py pairs a run's full and no-force evaluations, takes the training seed
    from the run's name, leaves the protocol's own settings out of the overrides, and gives the gap."""
    def evaluation(obs, eta, frames):
        return {"exp_name": f"multistep-{obs}-tau8-case2-s3", "seed": 0,
                "counters": {"frames": frames, "train_seconds": 1800.0},
                "summary": {"eta": eta, "G": 100.0, "lost_hold_rate": 1 - eta}}

    (tmp_path / "x_multistep_full_case2.json").write_text(json.dumps(evaluation("full", 0.52, 1000)))
    (tmp_path / "x_multistep_no_force_case2.json").write_text(json.dumps(evaluation("no_force", 0.34, 1200)))
    (tmp_path / "x_soak_full.json").write_text(json.dumps({"command": (
        "-m velcro_rl.train logger=csv train.progress=false train.total_frames=10 train.max_minutes=5 "
        "hydra.run.dir=outputs/x/full env=case2 obs=full seed=3 loss.gamma=0.99 +env.task_kwargs.a=1")}))
    (tmp_path / "y_multistep_full_case2.json").write_text(json.dumps(evaluation("full", 0.40, 10)))
    (tmp_path / "z_multistep_full_case2.json").write_text(json.dumps(evaluation("full", 0.40, 10)))
    (tmp_path / "z_multistep_no_force_case2.json").write_text(json.dumps(evaluation("no_force", 0.30, 10)))
    (tmp_path / "z_soak_no_force.json").write_text(json.dumps({"command": "-m velcro_rl.train obs=no_force optim.lr=1e-4"}))
    proc = subprocess.run([sys.executable, str(_script("touch_summary.py")), "--dir", str(tmp_path)],
                          capture_output=True, text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    runs = {r["name"]: r for r in json.loads(proc.stdout.strip().splitlines()[-1])["runs"]}
    assert runs["x"]["gap_points"] == 18.0 and runs["x"]["train_seed"] == 3
    assert runs["x"]["overrides"] == "loss.gamma=0.99 +env.task_kwargs.a=1"
    assert runs["x"]["full"]["minutes"] == 30.0 and runs["x"]["no_force"]["decisions"] == 1200
    assert "gap_points" not in runs["y"] and runs["y"]["overrides"] is None
    assert runs["z"]["overrides"] == "optim.lr=1e-4"  # the pair's only soak record is the no-force one
    assert "| x | 3 | `loss.gamma=0.99 +env.task_kwargs.a=1` | 52 % (1,000, 30 min) | 34 % (1,200, 30 min) | +18 |" \
        in proc.stdout
    assert "paired" not in runs["x"]  # no episode records: nothing to pair


def test_touch_summary_pairs_outcomes_geometry_by_geometry():
    """The paired counts and McNemar's exact test of touch_summary, against counts done by hand; runs
    on different geometries are not paired."""
    _add_script_dirs()
    try:
        import touch_summary as ts
    finally:
        sys.path.pop(0)

    def episodes(successes, offset=0.0):
        return [{"index": i, "geometry": {"offset": [offset, float(i)]}, "success": ok}
                for i, ok in enumerate(successes)]

    full = episodes([True] * 5 + [True, False, False])
    no_force = episodes([False] * 5 + [True, False, True])
    paired = ts.paired_outcomes(full, no_force)
    assert (paired["both"], paired["full_only"], paired["no_force_only"], paired["neither"]) == (1, 5, 1, 1)
    # 6 discordant strips, 1 against: two-sided p = 2 (C(6,0) + C(6,1)) / 2^6 = 14 / 64
    assert paired["sign_test_p"] == pytest.approx(14 / 64)
    assert ts.paired_outcomes(full[:5], no_force[:5])["sign_test_p"] == pytest.approx(2 / 32)
    assert ts.paired_outcomes(full, episodes([False] * 8, offset=1.0)) is None
    assert ts.paired_outcomes(full, no_force[:-1]) is None


def test_value_calibration_compares_q_with_the_returns_of_a_real_checkpoint(tmp_path):
    """studies/touch/value_calibration.py on a tiny training run's checkpoint (fake velcro env): its
    returns are the replay's own discounted rewards, episode by episode, and the figures are finite."""
    _add_script_dirs()
    try:
        import value_calibration as vc
    finally:
        sys.path.pop(0)
    np.testing.assert_allclose(vc.discounted_returns(np.array([1.0, 2.0, 3.0]), np.array([1, 2, 1]), 0.5),
                               [1.0 + 0.5 * (2.0 + 0.25 * 3.0), 2.0 + 0.25 * 3.0, 3.0])
    run_dir = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO / "tests"), str(REPO)]), HYDRA_FULL_ERROR="1")
    train = subprocess.run(
        [sys.executable, "-m", "velcro_rl.train", "logger=csv", "env_factory=app_fakes:fake_load",
         "+env.task_kwargs.time_limit=12", "env.norm_steps=10", "train.progress=false", "train.frames_per_batch=20",
         "train.learning_starts=20", "train.updates_per_batch=1", "train.total_frames=120", "train.max_minutes=null",
         "replay.batch_size=8", "eval.episodes=1", "agent.qnet.mlp_hidden=[32,32]", "agent.qnet.lstm_hidden=16",
         "agent.qnet.tactile_lstm_hidden=16", "agent.qnet.tactile_hidden=32", "agent.qnet.feature_dim=16",
         "tau=2", f"hydra.run.dir={run_dir}"],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=240)
    assert train.returncode == 0, train.stderr[-3000:]
    out = tmp_path / "cal.json"
    proc = subprocess.run([sys.executable, str(_script("value_calibration.py")), str(run_dir),
                           "--out", str(out)], cwd=REPO, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    row = json.loads(proc.stdout.strip().splitlines()[-1])["runs"][0]
    assert row["episodes"] >= 1 and row["decisions"] >= row["episodes"]
    assert all(np.isfinite(row[k]) for k in ("mean_q_taken", "mean_return", "fixed_point_with_ends"))
    # the figures are the replay's: recompute the mean reward of the episodes it used
    from tensordict import TensorDict

    from velcro_rl.utils.checkpoint import load_checkpoint

    _, ckpt = load_checkpoint(run_dir)
    storage = TensorDict.load_memmap(ckpt / "replay" / "buffer" / "storage")
    episodes = vc.episode_indices(storage)
    assert episodes and all(bool(storage["next", "terminated"][e[-1]]) for e in episodes)
    rows = np.concatenate(episodes[-500:])
    reward = storage["next", "reward"].reshape(-1).numpy()[rows]
    assert row["mean_reward_per_decision"] == pytest.approx(float(reward.mean()), rel=1e-5)
    assert json.loads(out.read_text())["runs"][0]["decisions"] == len(rows)


def test_checkpoint_curve_evaluates_every_checkpoint_once(tmp_path, monkeypatch):
    """studies/learning/checkpoint_curve.py: one point per checkpoint (its minutes, decisions and
    greedy success per case, every episode's outcome), and a second call evaluates nothing again."""
    _add_script_dirs()
    sys.path.insert(0, str(REPO / "tests"))
    import checkpoint_curve as cc
    from test_resume import _tiny_cfg

    from velcro_rl.training.trainer import Trainer

    cfg = _tiny_cfg(tmp_path / "run", frames=30)
    cfg["checkpoint"] = {"every_frames": 10, "keep": 10}
    trainer = Trainer(cfg, run_dir=tmp_path / "run")
    try:
        trainer.run()
    finally:
        trainer.close()
    out = tmp_path / "curve.json"
    first = cc.main([str(tmp_path / "run"), "--out", str(out), "--cases", "1", "--episodes", "2"])
    assert [p["decisions"] for p in first["curve"]] == [10, 20, 30]
    saved = json.loads(out.read_text())
    assert all(len(p["cases"]["1"]["success"]) == 2 for p in saved["points"])
    assert [p["cases"]["1"]["eta"] for p in saved["points"]] == [c["eta_case1"] for c in first["curve"]]
    calls = []
    monkeypatch.setattr(cc, "evaluate_point", lambda *a, **k: calls.append(a))
    again = cc.main([str(tmp_path / "run"), "--out", str(out), "--cases", "1", "--episodes", "2"])
    assert calls == [] and again["curve"] == first["curve"]


def test_compare_arms_pairs_the_same_seed_and_geometries(tmp_path):
    """studies/learning/compare_arms.py: arm A against arm B per seed and mark, episode by episode."""
    _add_script_dirs()
    import compare_arms

    def write(label, successes):
        points = [{"checkpoint": f"step_{i}", "minutes": 15.0 * (i + 1), "decisions": 1000 * (i + 1),
                   "cases": {"2": {"eta": sum(s) / len(s), "success": s}}} for i, s in enumerate(successes)]
        (tmp_path / f"{label}.json").write_text(json.dumps({"study": "checkpoint_curve", "label": label,
                                                            "points": points, "curve": [{}] * len(points)}))

    write("base_s0", [[True, False, False, False], [True, True, False, False]])
    write("fast_s0", [[True, True, True, True], [True, True, True, False]])
    write("fast_s1", [[True, True, True, True]])  # no base run of seed 1: not compared
    out = compare_arms.main(["base", "fast", "--dir", str(tmp_path)])
    assert out["seeds"] == [0]
    first, second = out["rows"]["0"]
    assert (first["both"], first["a_only"], first["b_only"], first["neither"]) == (1, 0, 3, 0)
    assert first["sign_test_p"] == 0.25  # 3 discordant pairs, all one way: 2 * (1/2)^3
    assert (second["a_only"], second["b_only"], second["eta"]) == (0, 1, [0.5, 0.75])


def test_by_kind_splits_case_3_by_the_test_sets_surfaces(tmp_path):
    """studies/learning/by_kind.py: tactile-greedy's committed case-3 episodes split into the first 100
    geometries' flats and cylinders (test_set(3)), adding up to its summary; a file whose geometry
    disagrees with the test set is refused, as is a file of another case."""
    _add_script_dirs()
    import by_kind

    kinds = by_kind._kinds(100)
    committed = REPO / "results" / "baselines" / "tactile_greedy_case3.json"
    (row,) = by_kind.rows(committed, kinds)
    episodes = sorted(json.loads(committed.read_text())["episodes"], key=lambda e: e["index"])[:100]
    assert row["flat"][1] + row["cylinder"][1] == 100 and row["flat"][1] == kinds.count("flat")
    assert row["flat"][0] + row["cylinder"][0] == sum(e["success"] for e in episodes)
    assert row["cylinder"][0] == sum(e["success"] for e in episodes if e["geometry"]["kind"] == "cylinder")
    tampered = json.loads(committed.read_text())
    first_flat = next(e for e in tampered["episodes"] if kinds[e["index"]] == "flat")
    first_flat["geometry"]["kind"] = "cylinder"
    (tmp_path / "t.json").write_text(json.dumps(tampered))
    with pytest.raises(ValueError, match=f"episode {first_flat['index']} is a cylinder"):
        by_kind.rows(tmp_path / "t.json", kinds)
    with pytest.raises(ValueError, match="case 2, not case 3"):
        by_kind.rows(REPO / "results" / "baselines" / "tactile_greedy_case2.json", kinds)
