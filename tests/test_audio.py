"""The audio reward (issue 41): the simulator's microphone, the estimator, and reward=audio training.

Microphone: the same seed gives the same sound; bursts sit where hooks broke and only noise where none
did; the sound changes no other output. Estimator: recovers hook counts from synthetic bursts within
a stated tolerance, saves and loads, refuses bad recordings by name. Training: a tiny reward=audio run
on the real simulator fits its estimator once, saves it in the run dir, and trains on the estimate.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from velcro_rl.audio import AudioRewardEstimator
from velcro_rl.audio.env import AudioRewardEnvironment
from velcro_rl.baselines import GeomGreedy
from velcro_rl.envs import load, spec, test_set
from velcro_rl.envs.microphone import BURST_LENGTH_S, Microphone

RATE, DURATION, DT, INTERVAL = 16000, 0.5, 0.5 / 105, 7
N = 8000  # samples per action


def _greedy_episode(env, max_steps: int, episodes: int = 1):
    """[(reward, discount, observation)] of GeomGreedy's first ``max_steps`` actions of each episode."""
    out = []
    for _ in range(episodes):
        policy = GeomGreedy()
        ts = env.reset()
        out.append((ts.reward, ts.discount, ts.observation))
        for _ in range(max_steps):
            if ts.last():
                break
            ts = env.step(policy(ts))
            out.append((ts.reward, ts.discount, ts.observation))
    return out


@pytest.fixture(scope="module")
def geometry():
    return test_set(2)[0]


@pytest.fixture(scope="module")
def greedy_pair():
    """GeomGreedy's first 16 actions of two case-2 episodes (geometries drawn from the seed), without and
    with the microphone (same seed)."""
    plain = _greedy_episode(load("case2", seed=3, privileged=True), 16, episodes=2)
    heard = _greedy_episode(load("case2", seed=3, privileged=True, microphone=True), 16, episodes=2)
    return plain, heard


# ------------------------------------------------------------------------------------------ microphone
def test_microphone_changes_no_other_output(greedy_pair):
    plain, heard = greedy_pair
    assert len(plain) == len(heard) and sum(r or 0 for r, _, _ in plain) > 0  # some hooks broke
    for (r0, d0, o0), (r1, d1, o1) in zip(plain, heard):
        assert r0 == r1 and d0 == d1
        assert set(o1) == set(o0) | {spec.AUDIO}
        for key in o0:
            assert np.array_equal(o0[key], o1[key]), key


def test_microphone_observation_shape_and_reset_silence(greedy_pair):
    _, heard = greedy_pair
    for _, _, obs in heard:
        assert obs[spec.AUDIO].shape == (N,) and obs[spec.AUDIO].dtype == np.float32
    assert not heard[0][2][spec.AUDIO].any()  # after a reset: silence
    env = load("case2", microphone=True, audio_sample_rate=48000, action_duration=0.25)
    assert env.observation_spec()[spec.AUDIO].shape == (12000,)


def test_same_seed_same_sound_other_seed_other_sound(geometry, greedy_pair):
    _, heard = greedy_pair
    again = _greedy_episode(load("case2", seed=3, privileged=True, microphone=True), 6)
    other = _greedy_episode(load(geometry, seed=4, privileged=True, microphone=True), 6)
    for (_, _, a), (_, _, b), (_, _, c) in zip(heard[1:7], again[1:], other[1:]):
        assert np.array_equal(a[spec.AUDIO], b[spec.AUDIO])
        assert not np.array_equal(a[spec.AUDIO], c[spec.AUDIO])


def test_sound_is_loud_where_hooks_broke_and_noise_where_none_did(greedy_pair):
    """Real episode, quiet room (noise 0.1): every action that broke hooks is louder than every one
    that broke none, and the quiet ones hold only the room noise (RMS 0.1 within 15 %)."""
    _, heard = greedy_pair
    steps = [s for s in heard if s[0] is not None]  # not the resets
    energy = np.array([np.sum(obs[spec.AUDIO].astype(float) ** 2) for _, _, obs in steps])
    broke = np.array([r > 0 for r, _, _ in steps])
    assert broke.any() and (~broke).any()
    assert energy[broke].min() > 1.5 * energy[~broke].max()
    assert np.allclose(np.sqrt(energy[~broke] / N), 0.1, rtol=0.15)


def test_bursts_sit_at_the_release_times():
    """A strip step ending at MuJoCo step 70 breaks 4 hooks: their sound lies in the 33 ms before it
    plus a burst's length, and nowhere else rises above the noise."""
    mic = Microphone(RATE, DURATION, noise=0.01, seed=0)
    sound = mic.record([(70, 4)], DT, INTERVAL).astype(float)
    end = 70 * DT
    start, stop = round((end - INTERVAL * DT) * RATE), round((end + BURST_LENGTH_S) * RATE)
    inside, outside = sound[start:stop] ** 2, np.concatenate([sound[:start], sound[stop:]]) ** 2
    assert inside.sum() > 0.95 * (inside.sum() + outside.sum())
    assert np.sqrt(outside.mean()) < 0.012  # room noise only
    quiet = mic.record([], DT, INTERVAL).astype(float)
    assert np.sqrt(np.mean(quiet ** 2)) == pytest.approx(0.01, rel=0.1)


def test_microphone_parameters_are_checked_by_name():
    with pytest.raises(ValueError, match="audio_noise"):
        load("case2", microphone=True, audio_noise=-1.0)
    with pytest.raises(ValueError, match="audio_sample_rate"):
        load("case2", microphone=True, audio_sample_rate=8000)
    with pytest.raises(ValueError, match="microphone"):
        load("case2", microphone="yes")


# ------------------------------------------------------------------------------------------ estimator
def _synthetic(mic: Microphone, rng, actions: int):
    """``(recording, hooks)``: actions breaking 0 (half of them), 1-3 or 6-12 hooks at random strip steps."""
    sounds, hooks = [], []
    for _ in range(actions):
        kind = rng.integers(4)
        count = 0 if kind < 2 else int(rng.integers(1, 4)) if kind == 2 else int(rng.choice([6, 12]))
        breaks = []
        left = count
        while left:
            n = int(min(left, rng.integers(1, 7)))
            breaks.append((int(rng.integers(1, 16)) * INTERVAL, n))
            left -= n
        sounds.append(mic.record(breaks, DT, INTERVAL).astype(float))
        hooks.append(count)
    return np.concatenate(sounds), np.asarray(hooks, float)


@pytest.fixture(scope="module")
def fitted():
    """``(estimator, microphone)``: fitted on 160 synthetic actions at noise 0.3 (:func:`_reference`)."""
    recording, hooks = _reference()
    return AudioRewardEstimator().fit(recording, hooks, sample_rate=RATE), Microphone(RATE, DURATION, 0.3, seed=2)


def _reference():
    return _synthetic(Microphone(RATE, DURATION, noise=0.3, seed=1), np.random.default_rng(0), 160)


def test_estimator_recovers_hook_counts_from_synthetic_bursts(fitted):
    """Tolerance: on 60 fresh actions (noise 0.3) the median error is under 1 hook, silent actions
    read under 0.5, and the total is within 20 % (a burst's loudness varies by 66 % in energy from hook
    to hook: the reference's and the test's sums each vary by several per cent)."""
    est, mic = fitted
    recording, hooks = _synthetic(mic, np.random.default_rng(1), 60)
    estimates = np.array([est.estimate(recording[i * N:(i + 1) * N]) for i in range(hooks.size)])
    assert np.median(np.abs(estimates - hooks)) < 1.0
    assert np.all(estimates[hooks == 0] < 0.5)
    assert estimates.sum() == pytest.approx(hooks.sum(), rel=0.2)
    assert np.corrcoef(estimates, hooks)[0, 1] > 0.9


def test_fit_with_a_total_or_a_whole_strip(fitted):
    est, _ = fitted
    recording, hooks = _reference()
    by_total = AudioRewardEstimator().fit(recording, float(hooks.sum()))
    assert by_total.scale == pytest.approx(est.scale)
    whole = AudioRewardEstimator().fit(recording)  # None: the recording peeled 216 hooks
    assert whole.scale == pytest.approx(est.scale * 216 / hooks.sum())
    shrunk = AudioRewardEstimator().fit(recording, hooks, calibration="least_squares")
    assert 0 < shrunk.scale < est.scale


def test_save_load_round_trip_and_bad_files(fitted, tmp_path):
    est, mic = fitted
    path = est.save(tmp_path / "est.json")
    back = AudioRewardEstimator.load(path)
    audio = mic.record([(35, 6)], DT, INTERVAL)
    assert back.estimate(audio) == est.estimate(audio) > 0
    assert back.to_dict() == est.to_dict()
    (tmp_path / "cut.json").write_text(path.read_text()[:200])
    with pytest.raises(ValueError, match="cut.json.*invalid JSON"):
        AudioRewardEstimator.load(tmp_path / "cut.json")
    data = json.loads(path.read_text())
    for change, message in (({"filter": data["filter"][:-1]}, "filter has shape"), ({"format": "x"}, "not an audio"),
                            ({"scale": float("nan")}, "not finite"), ({"version": 99}, "version")):
        (tmp_path / "bad.json").write_text(json.dumps({**data, **change}))
        with pytest.raises(ValueError, match=message):
            AudioRewardEstimator.load(tmp_path / "bad.json")
    del data["background"]
    (tmp_path / "bad.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="lacks.*background"):
        AudioRewardEstimator.load(tmp_path / "bad.json")
    with pytest.raises(ValueError, match="cannot read"):
        AudioRewardEstimator.load(tmp_path / "absent.json")


def test_bad_recordings_are_refused_by_name(fitted):
    est, mic = fitted
    audio = mic.record([], DT, INTERVAL)
    cases = [
        (np.stack([audio, audio], 1), "1-D.*several channels"),
        ((audio * 32768).astype(np.int16), "floating-point.*int16"),
        (np.zeros(0, np.float32), "empty"),
        (np.where(np.arange(N) == 5, np.nan, audio), "non-finite"),
        (audio[: N // 2], "4000 samples.*8000"),
    ]
    for bad, message in cases:
        with pytest.raises(ValueError, match=message):
            est.estimate(bad)
    with pytest.raises(ValueError, match="sample_rate is 44100"):
        est.estimate(audio, sample_rate=44100)
    with pytest.raises(ValueError, match="sample_rate is 8000"):
        AudioRewardEstimator().fit(np.tile(audio, 4), sample_rate=8000)
    with pytest.raises(ValueError, match="nothing stands above"):
        AudioRewardEstimator().fit(np.tile(audio, 4) * 0 + 0.1)
    with pytest.raises(ValueError, match="2 actions"):
        AudioRewardEstimator().fit(np.tile(audio, 3), [1, 2])
    with pytest.raises(RuntimeError, match="not fitted"):
        AudioRewardEstimator().estimate(audio)


# ------------------------------------------------------------------------------------------ reward env
def test_audio_reward_env_reports_the_estimate_and_no_sound(fitted, geometry):
    """Each step's reward is the estimate from the same-seed microphone env's sound; the true count
    stays readable; no ``audio`` in the observations or their spec."""
    est, _ = fitted
    heard = load(geometry, seed=3, privileged=True, microphone=True)
    wrapped = AudioRewardEnvironment(load(geometry, seed=3, privileged=True, microphone=True), est)
    assert spec.AUDIO not in wrapped.observation_spec()
    reference = _greedy_episode(heard, 10)
    policy = GeomGreedy()
    ts = wrapped.reset()
    estimated = 0
    for reward, _, obs in reference[1:]:
        ts = wrapped.step(policy(ts))
        assert spec.AUDIO not in ts.observation
        assert ts.reward == est.estimate(obs[spec.AUDIO])
        assert wrapped.true_reward == reward
        estimated += ts.reward > 0
    assert estimated > 0
    with pytest.raises(ValueError, match="microphone"):
        AudioRewardEnvironment(load(geometry), est)


# ------------------------------------------------------------------------------------------ training
def _tiny_audio_run(tmp_path, *overrides):
    from hydra import compose, initialize_config_dir
    from tiny_training import TINY_REAL

    from velcro_rl.train import Trainer

    conf = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "conf")
    with initialize_config_dir(config_dir=conf, version_base=None):
        cfg = compose("train", overrides=[*TINY_REAL, "reward=audio", "train.async_collection=false", *overrides])
    trainer = Trainer(cfg, run_dir=tmp_path, groups={"reward": "audio"})
    try:
        summary = trainer.run()
        stored = trainer.replay.buffer.storage
        rows = stored[: len(stored)]
        rewards = rows.get(("next", "reward")).reshape(-1)[rows.get("valid").reshape(-1)]  # not the padding
        return trainer, summary, rewards
    finally:
        trainer.close()


@pytest.mark.timeout(240)
def test_reward_audio_fits_its_estimator_once_and_trains(tmp_path):
    """reward=audio on the real simulator: the estimator is fitted on a reference peel and saved in the
    run dir, the training env is the audio-reward env (no sound in its observations), a gradient step
    is taken, and resuming keeps reward=audio (a changed selection is refused)."""
    from velcro_rl.train import Trainer

    trainer, summary, rewards = _tiny_audio_run(tmp_path, "reward.audio_noise=0.3")
    dm_env = trainer.env.base_env._env
    assert isinstance(dm_env, AudioRewardEnvironment) and dm_env.task.microphone.noise == 0.3
    assert spec.AUDIO not in trainer.env.observation_spec.keys(True, True)
    assert summary["counters"]["frames"] == 20 and summary["counters"]["updates"] >= 1
    assert rewards.isfinite().all() and (rewards >= 0).all()
    path = tmp_path / "audio_estimator.json"
    est = AudioRewardEstimator.load(path)
    assert est.info["reference_audio_noise"] == 0.3 and est.info["reference_hooks"] > 0
    with pytest.raises(ValueError, match="group 'reward'"):
        Trainer({"resume": str(tmp_path)}, overrides=["reward=simulator", f"resume={tmp_path}"])
    fitted_at = path.stat().st_mtime_ns
    resumed = Trainer({"resume": str(tmp_path)}, overrides=["train.total_frames=30"])
    try:
        resumed.run()
    finally:
        resumed.close()
    assert path.stat().st_mtime_ns == fitted_at  # fitted once per run: the resumed run reuses it


@pytest.mark.timeout(240)
def test_reward_audio_replaces_each_primitive_reward_before_the_macro_sum(fitted, tmp_path):
    """An estimator that hears 1,000 in every frame (background -1,000) gives each primitive ~61,000
    (61 frames): every stored decision's reward is a whole multiple k of it, k in 1..tau the
    primitives the macro-action summed, none the simulator's count."""
    est, _ = fitted
    data = est.to_dict()
    data.update(filter=[0.0] * len(data["filter"]), background=-1000.0, spread=0.0, scale=1.0)
    loud = AudioRewardEstimator.from_dict(data)
    frames = loud.spectrogram(np.zeros(N)).shape[1]
    path = loud.save(tmp_path / "loud.json")
    _, _, rewards = _tiny_audio_run(tmp_path / "run", f"reward.estimator={path}")
    multiples = rewards.double().numpy() / (1000.0 * frames)
    assert np.allclose(multiples, np.round(multiples)) and 1 <= multiples.min() and multiples.max() <= 8
    assert not (tmp_path / "run" / "audio_estimator.json").exists()  # the given estimator, not a fitted one
