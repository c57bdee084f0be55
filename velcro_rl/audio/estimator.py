"""``AudioRewardEstimator``: hooks broken per action, estimated from the action's sound (the paper's method).

The paper (Yuan, Häni, Isler, ICRA 2021) estimated the reward on its robot from a microphone: a
reference recording of a peel (~30 s), its spectrum thresholded and averaged over time as a
frequency-domain filter, a 1D convolution that removes the background noise, and the filtered signal
taken as the amount peeled. Here, step by step (scipy.signal):

1. **Spectrum.** The power spectrogram ``P[f, t]`` of each action's recording (Hann frames of
   ``nperseg`` samples, ``hop`` apart: 16 ms / 8 ms at 16 kHz; no frame straddles two actions).
2. **The filter** (fitted on the reference). The noise floor ``N[f]`` is the median over time of each
   frequency's power; the spectrum is thresholded against it (``max(P - c N, 0)``, ``c`` =
   ``filter_threshold``) and averaged over time, ``X[f]``. The filter weighs each frequency by
   ``X / N^2`` (an energy detector's weighting of a faint sound in coloured noise: heavy where peeling
   stands out over little noise, nothing where the power never rises above ``c N``, e.g. the steady
   hum), scaled so that ``sum(W N) = 1``. Each frame's filtered power is ``e[t] = sum_f W[f] P[f, t]``.
   With the default ``c = 1`` (the floor itself) a frequency that only noise reaches keeps a weight
   near ``1 / (2 N)`` (a whitening), one where peeling is heard more: measured at noise 1.0 this beat
   ``c`` = 2, 4 and 8 (fewer false alarms, smaller errors; docs/audio.md).
3. **The convolution.** ``e`` is smoothed by a short Hann kernel (``smoothing_frames``: about a release
   burst's length), and the background is removed: ``b``, the median of the reference's smoothed
   ``e`` (most frames of a peel are quiet), is subtracted and only frames that stand more than
   ``detect_threshold`` times its spread ``s`` (1.4826 x the median absolute deviation) above it are
   kept: ``(e - b) [e - b > k s]`` is the sound of peeling.
4. **Calibration.** Its sum over an action's frames times ``scale`` is the estimate of the hooks
   broken; ``scale`` makes the estimates of the reference's actions add up to the hooks it peeled
   (216: a whole strip), or, on request, is fitted by least squares to its hooks per action.

``estimate(audio)`` takes one action's samples (1-D float, the fitted rate and length) and refuses
anything else by name (a stereo array, integer PCM, NaN, the wrong length or rate): a wrong reward
would never be noticed in training. ``save`` / ``load``: a small JSON file.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import signal

FORMAT = "velcro_rl.audio.AudioRewardEstimator"
VERSION = 1
FULL_STRIP_HOOKS = 216
"""Hooks of the default strip (36 x 6 nodes): the total of a whole peel, ``fit``'s default."""
_SETTINGS = ("sample_rate", "action_duration", "nperseg", "hop", "filter_threshold", "detect_threshold",
             "smoothing_frames")
_FITTED = ("filter", "background", "spread", "scale")
CALIBRATIONS = ("total", "least_squares")


def _positive(name: str, value, integer: bool = False):
    ok = isinstance(value, (int, np.integer) if integer else (int, float, np.integer, np.floating))
    if not ok or isinstance(value, bool) or not math.isfinite(float(value)) or value <= 0:
        kind = "a positive integer" if integer else "a positive number"
        raise ValueError(f"AudioRewardEstimator: {name} must be {kind}, got {value!r}")
    return int(value) if integer else float(value)


def check_recording(audio, what: str = "recording") -> np.ndarray:
    """``audio`` as a float64 1-D array, or ``ValueError`` naming what is wrong with it: not 1-D (a
    stereo or multi-channel array: pass one channel), not floating point (integer PCM: scale it to
    floats first), empty, or not finite."""
    array = np.asarray(audio)
    if array.ndim != 1:
        raise ValueError(f"{what} must be a 1-D array of one channel's samples, got shape {array.shape}"
                         + (" (several channels: pass one, e.g. audio[:, 0])" if array.ndim == 2 else ""))
    if not np.issubdtype(array.dtype, np.floating):
        raise ValueError(f"{what} must hold floating-point samples, got dtype {array.dtype} "
                         "(integer PCM: convert it to floats, e.g. pcm / 32768.0)")
    if array.size == 0:
        raise ValueError(f"{what} is empty")
    if not np.isfinite(array).all():
        raise ValueError(f"{what} holds {int(np.count_nonzero(~np.isfinite(array)))} non-finite samples (NaN or inf)")
    return array.astype(np.float64)


class AudioRewardEstimator:
    """Hooks broken in one action, from the action's sound (method: the module docstring).

    Args:
      sample_rate: the recordings' sample rate (Hz).
      action_duration: seconds of one action's recording.
      nperseg: samples per spectrogram frame.
      hop: samples between frames.
      filter_threshold: the threshold (x the noise floor) a frequency's power is measured above to
        shape the filter.
      detect_threshold: how far (x the background's spread) the filtered power must stand above the
        background to count as peeling.
      smoothing_frames: width (frames) of the Hann kernel that smooths the filtered power.

    Use :meth:`fit` (a recording and the hooks it peeled) or :meth:`fit_reference` (one peel of a
    microphone env), then :meth:`estimate`; :meth:`save` / :meth:`load` keep a fitted estimator.
    """

    def __init__(self, sample_rate: int = 16000, action_duration: float = 0.5, nperseg: int = 256, hop: int = 128,
                 filter_threshold: float = 1.0, detect_threshold: float = 3.0, smoothing_frames: int = 3):
        self.sample_rate = _positive("sample_rate", sample_rate, integer=True)
        self.action_duration = _positive("action_duration", action_duration)
        self.nperseg = _positive("nperseg", nperseg, integer=True)
        self.hop = _positive("hop", hop, integer=True)
        if self.hop > self.nperseg:
            raise ValueError(f"AudioRewardEstimator: hop ({hop}) must not exceed nperseg ({nperseg})")
        self.filter_threshold = _positive("filter_threshold", filter_threshold)
        self.detect_threshold = float(detect_threshold)
        if not math.isfinite(self.detect_threshold) or self.detect_threshold < 0:
            raise ValueError(f"AudioRewardEstimator: detect_threshold must be a number >= 0, got {detect_threshold!r}")
        self.smoothing_frames = _positive("smoothing_frames", smoothing_frames, integer=True)
        self.action_samples = round(self.sample_rate * self.action_duration)
        if self.action_samples < self.nperseg:
            raise ValueError(f"AudioRewardEstimator: an action ({self.action_samples} samples) is shorter than one "
                             f"spectrogram frame (nperseg={self.nperseg})")
        self.filter: np.ndarray | None = None
        """[nperseg // 2 + 1] the frequency-domain filter ``W`` (None until fitted)."""
        self.background = math.nan
        self.spread = math.nan
        self.scale = math.nan
        self.info: dict[str, Any] = {}
        """How it was fitted: hooks, actions, the calibration, the reference's noise (JSON-able)."""

    # ------------------------------------------------------------------ the signal chain
    @property
    def fitted(self) -> bool:
        return self.filter is not None

    def spectrogram(self, audio: np.ndarray) -> np.ndarray:
        """[nperseg // 2 + 1, frames] power spectrogram of a checked 1-D recording."""
        if audio.size < self.nperseg:
            raise ValueError(f"recording of {audio.size} samples is shorter than one spectrogram frame "
                             f"({self.nperseg} samples)")
        _, _, z = signal.stft(audio, fs=self.sample_rate, window="hann", nperseg=self.nperseg,
                              noverlap=self.nperseg - self.hop, boundary=None, padded=False, detrend=False)
        return np.abs(z) ** 2

    def _kernel(self) -> np.ndarray:
        kernel = signal.windows.hann(self.smoothing_frames + 2)[1:-1]
        return kernel / kernel.sum()

    def _filtered(self, power: np.ndarray) -> np.ndarray:
        """[frames] the filtered power, smoothed (steps 2 and 3 before the background)."""
        return np.convolve(self.filter @ power, self._kernel(), mode="same")

    def envelope(self, audio, sample_rate: int | None = None) -> np.ndarray:
        """[frames] the sound of peeling in ``audio`` (any length of at least one frame): the filtered,
        smoothed power less the background, uncalibrated."""
        self._require_fitted()
        audio = self._check_rate(check_recording(audio, "audio"), sample_rate, check_length=False)
        excess = self._filtered(self.spectrogram(audio)) - self.background
        return np.where(excess > self.detect_threshold * self.spread, excess, 0.0)

    def activity(self, audio, sample_rate: int | None = None) -> float:
        """The uncalibrated amount of peeling heard in one action's ``audio`` (the envelope's sum)."""
        self._require_fitted()
        self._check_rate(check_recording(audio, "audio"), sample_rate, check_length=True)
        return float(self.envelope(audio).sum())

    def estimate(self, audio, sample_rate: int | None = None) -> float:
        """Estimated hooks broken in the action whose sound is ``audio``.

        Args:
          audio: one action's samples, 1-D floating point, ``action_samples`` long.
          sample_rate: the recording's rate, if known: refused unless it is the fitted one.

        Raises:
          ValueError: naming the fault (shape, dtype, empty, non-finite, length, rate).
          RuntimeError: before :meth:`fit`.
        """
        return float(self.scale * self.activity(audio, sample_rate))

    # ------------------------------------------------------------------ fitting
    def fit(self, recording, hooks: float | Sequence[float] | None = None,
            sample_rate: int | None = None, calibration: str = "total") -> AudioRewardEstimator:
        """Fits the filter, the background and the calibration on a reference recording.

        Args:
          recording: the reference: 1-D float samples of one peel (the actions' recordings end to end).
          hooks: the hooks it peeled: per action (a sequence; the recording must then be exactly
            ``len(hooks) * action_samples`` long), or the total (a number), or None: a whole default
            strip (``FULL_STRIP_HOOKS`` = 216).
          sample_rate: the recording's rate (Hz); refused unless it is the estimator's.
          calibration: ``"total"`` (the estimates of the reference's actions add up to its hooks) or
            ``"least_squares"`` (the scale that minimises the squared error of hooks per action; it
            shrinks toward zero as the sound of a count varies: measured, returns 12-17 % short on
            GeomGreedy peels, docs/audio.md).

        Returns:
          self.

        Raises:
          ValueError: a bad recording or rate (named), hooks that do not match the recording, a
            recording with nothing heard above its noise floor, or no hook peeled.
        """
        if calibration not in CALIBRATIONS:
            raise ValueError(f"calibration must be one of {CALIBRATIONS}, got {calibration!r}")
        audio = self._check_rate(check_recording(recording, "reference recording"), sample_rate, check_length=False)
        per_action = None
        if hooks is None:
            total = float(FULL_STRIP_HOOKS)
        elif np.ndim(hooks) == 0:
            total = float(hooks)
        else:
            per_action = np.asarray(hooks, dtype=np.float64).reshape(-1)
            if audio.size != per_action.size * self.action_samples:
                raise ValueError(f"reference recording has {audio.size} samples, but {per_action.size} actions of "
                                 f"{self.action_samples} samples ({self.action_duration} s at {self.sample_rate} Hz) "
                                 f"make {per_action.size * self.action_samples}")
            total = float(per_action.sum())
        if calibration == "least_squares" and per_action is None:
            raise ValueError("calibration='least_squares' needs hooks per action (a sequence), got a total")
        if not math.isfinite(total) or total <= 0 or (per_action is not None and (per_action < 0).any()):
            raise ValueError(f"hooks must be counts >= 0 adding up to more than 0, got {hooks!r}")
        segments = self._segments(audio)  # frames never straddle two actions, as in estimate
        powers = [self.spectrogram(segment) for segment in segments]
        power = np.concatenate(powers, axis=1)
        floor = np.median(power, axis=1)
        floor = np.maximum(floor, 1e-12 * max(float(floor.max()), 1e-30))
        excess = np.maximum(power - self.filter_threshold * floor[:, None], 0.0).mean(axis=1)
        if not excess.any():
            raise ValueError("reference recording: nothing stands above its noise floor (no peeling heard), so "
                             "no filter can be made")
        weights = excess / floor ** 2
        self.filter = weights / float(weights @ floor)
        filtered = np.concatenate([self._filtered(p) for p in powers])
        self.background = float(np.median(filtered))
        self.spread = float(1.4826 * np.median(np.abs(filtered - self.background)))
        self.scale = 1.0
        activity = np.array([self.envelope(s).sum() for s in segments])
        if calibration == "least_squares":
            denominator = float(activity @ activity)
            scale = float(activity @ per_action) / denominator if denominator > 0 else math.nan
        else:
            scale = total / float(activity.sum()) if activity.sum() > 0 else math.nan
        if not math.isfinite(scale) or scale <= 0:
            self.filter = None
            raise ValueError("reference recording: no peeling was heard above the background, so the estimate "
                             "cannot be calibrated to hooks")
        self.scale = scale
        self.info = {"hooks": total, "actions": len(segments), "calibration": calibration,
                     "samples": int(audio.size)}
        if per_action is not None and len(segments) == per_action.size:
            errors = np.abs(scale * activity - per_action)
            self.info.update(fit_median_error=float(np.median(errors)), fit_p90_error=float(np.percentile(errors, 90)))
        return self

    def fit_reference(self, env, policy=None, seed: int | None = 0, calibration: str = "total",
                      **kwargs) -> AudioRewardEstimator:
        """Fits on one peel of a microphone env (:func:`velcro_rl.audio.reference.record_peel`: the
        GeomGreedy baseline by default), calibrated to its true hooks (``calibration``).

        Args:
          env: a ``control.Environment`` built with ``microphone=True`` (and ``privileged=True`` for
            the default policy), or a name or geometry for :func:`velcro_rl.envs.load` (built so).
          policy: ``policy(timestep) -> action``; default GeomGreedy.
          seed: the env seed of the peel (None: the env as it is).
          calibration: as in :meth:`fit` (the peel's hooks per action are known).
          **kwargs: task or model parameters for a name or geometry (e.g. ``audio_noise=0.3``).

        Returns:
          self (its ``info`` says what the peel was).
        """
        from velcro_rl.audio.reference import record_peel

        peel = record_peel(env, policy=policy, seed=seed, **kwargs)
        if peel.sample_rate != self.sample_rate or peel.recording.size != len(peel.hooks) * self.action_samples:
            raise ValueError(f"the env's microphone records {peel.sample_rate} Hz and "
                             f"{peel.recording.size // max(len(peel.hooks), 1)} samples per action; this estimator "
                             f"expects {self.sample_rate} Hz and {self.action_samples}")
        self.fit(peel.recording, peel.hooks, sample_rate=peel.sample_rate, calibration=calibration)
        self.info.update(peel.summary())
        return self

    def _segments(self, audio: np.ndarray) -> list[np.ndarray]:
        """Consecutive actions of a recording (a trailing part of at least one frame counts too)."""
        n = self.action_samples
        return [audio[i:i + n] for i in range(0, audio.size, n) if audio[i:i + n].size >= self.nperseg]

    # ------------------------------------------------------------------ checks
    def _require_fitted(self) -> None:
        if not self.fitted:
            raise RuntimeError("AudioRewardEstimator is not fitted: call fit, fit_reference or load first")

    def _check_rate(self, audio: np.ndarray, sample_rate, check_length: bool) -> np.ndarray:
        if sample_rate is not None and int(sample_rate) != self.sample_rate:
            raise ValueError(f"recording sample_rate is {sample_rate} Hz, but this estimator was made for "
                             f"{self.sample_rate} Hz: resample it, or fit an estimator at that rate")
        if check_length and audio.size != self.action_samples:
            raise ValueError(f"audio has {audio.size} samples, but one action is {self.action_samples} "
                             f"({self.action_duration} s at {self.sample_rate} Hz): wrong sample rate or action length?")
        return audio

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict[str, Any]:
        """The estimator as a JSON-able dict (:meth:`from_dict` reads it)."""
        self._require_fitted()
        return {"format": FORMAT, "version": VERSION, **{k: getattr(self, k) for k in _SETTINGS},
                "filter": [float(v) for v in self.filter], "background": self.background, "spread": self.spread,
                "scale": self.scale, "info": self.info}

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "estimator data") -> AudioRewardEstimator:
        """An estimator from :meth:`to_dict`'s output; ``ValueError`` naming ``source`` if it is not one."""
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ValueError(f"{source}: not an audio reward estimator (no format {FORMAT!r})")
        if data.get("version") != VERSION:
            raise ValueError(f"{source}: estimator file version {data.get('version')!r}, this library reads {VERSION}")
        missing = [k for k in (*_SETTINGS, *_FITTED) if k not in data]
        if missing:
            raise ValueError(f"{source}: estimator file lacks {missing}")
        try:
            estimator = cls(**{k: data[k] for k in _SETTINGS})
        except (TypeError, ValueError) as err:
            raise ValueError(f"{source}: bad estimator settings: {err}") from err
        try:
            weights = np.asarray(data["filter"], dtype=np.float64)
            values = [float(data[k]) for k in ("background", "spread", "scale")]
        except (TypeError, ValueError) as err:
            raise ValueError(f"{source}: the fitted values are not numbers: {err}") from err
        if weights.shape != (estimator.nperseg // 2 + 1,):
            raise ValueError(f"{source}: filter has shape {weights.shape}, nperseg={estimator.nperseg} needs "
                             f"({estimator.nperseg // 2 + 1},)")
        if not (np.isfinite(weights).all() and all(math.isfinite(v) for v in values)) or values[2] <= 0:
            raise ValueError(f"{source}: the fitted values are not finite (or the scale is not positive)")
        estimator.filter = weights
        estimator.background, estimator.spread, estimator.scale = values
        estimator.info = dict(data.get("info") or {})
        return estimator

    def save(self, path: str | os.PathLike) -> Path:
        """Writes the fitted estimator to ``path`` (JSON, a few kB); returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=1))
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> AudioRewardEstimator:
        """Reads an estimator written by :meth:`save`; ``ValueError`` naming the file if it is missing,
        corrupt or not an estimator."""
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as err:
            raise ValueError(f"cannot read the audio reward estimator {path}: {err}") from err
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}: not an audio reward estimator (invalid JSON: {err})") from err
        return cls.from_dict(data, source=str(path))
