"""The simulator's microphone: a synthetic sound track of each action, hook releases over room noise.

The paper estimated its reward from the sound of peeling (a microphone by the strip); this module makes
the sound the simulator would give, so that an audio reward estimator (``velcro_rl.audio``) can be judged
against the true count. ``load(..., microphone=True)`` adds the observation ``audio``: the action's
samples, float32, ``round(audio_sample_rate * action_duration)`` of them (8,000 by default).

The model (every constant below is a module attribute):

- **A hook's release is a short broadband burst.** Decaying white noise, ``A exp(-t / BURST_DECAY_S)``
  for ``BURST_LENGTH_S`` (2 ms decay, 10 ms long), band-limited to ``BURST_BAND_HZ`` (2-6 kHz, a
  4th-order Butterworth band-pass) and scaled so that its in-band envelope is ``A``. ``A`` has a mean of
  1 with per-hook jitter: log-normal, ``AMPLITUDE_JITTER`` (0.3) the standard deviation of ``log A``.
  Bursts add up (several hooks breaking together are louder, not one click).
- **At its time.** The physics breaks hooks once per strip step (``VelcroPhysics.hook_breaks`` records
  the step and the count); each hook broken at a strip step lets go at a time drawn uniformly over the
  strip interval that ended there (33 ms by default). A burst that would outlast the action is cut at
  its end: each action's recording starts fresh.
- **Over room noise** of RMS ``audio_noise`` (in units of a burst's mean envelope ``A = 1``): a
  low-frequency-heavy pink (1/f power above ``NOISE_CORNER_HZ``, flat below) share
  ``1 - HUM_SHARE`` of its power, fresh for every action, and mains hum (``HUM_HZ`` and its harmonics
  ``HUM_HARMONICS``) the rest, continuous over an episode (random phases drawn at its start).
- **Seeded.** The microphone draws from its own random stream, seeded from the env's seed (a seed
  sequence ``[seed, 2]``; the geometry draws use ``[seed, 1]``): the same seed gives the same sound, and
  the sound changes nothing else (physics, rewards and the other observations are those of
  ``microphone=False``, to the last bit). The observation after a reset is silence (zeros), as the tactile
  samples are zeros there.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import signal

BURST_BAND_HZ = (2000.0, 6000.0)
"""Band (Hz) of a release burst."""
BURST_DECAY_S = 0.002
"""Time constant (s) of a burst's exponential decay."""
BURST_LENGTH_S = 0.010
"""Length (s) of a burst (five decay times)."""
AMPLITUDE_JITTER = 0.3
"""Standard deviation of the log of a burst's envelope amplitude (mean amplitude 1)."""
NOISE_CORNER_HZ = 20.0
"""Below this frequency the room noise's pink spectrum is flat."""
HUM_HZ = 50.0
"""Mains hum fundamental (Hz)."""
HUM_HARMONICS = ((1, 1.0), (2, 0.5), (3, 0.25))
"""``(harmonic, relative amplitude)`` of the hum."""
HUM_SHARE = 0.2
"""Share of the room noise's power in the hum (the rest is pink noise)."""
MIN_SAMPLE_RATE = 16000
"""The lowest sample rate (Hz): the burst band must lie below the Nyquist frequency."""
MAX_SAMPLE_RATE = 192000
"""The highest sample rate (Hz)."""
STREAM = 2
"""The microphone's seed-sequence key: its stream is ``SeedSequence([seed, STREAM])``."""


def action_samples(sample_rate: int, action_duration: float) -> int:
    """Samples in one action's recording: ``round(sample_rate * action_duration)``."""
    return round(sample_rate * action_duration)


class Microphone:
    """Synthesises each action's sound from the hooks it broke (model: the module docstring).

    Args:
      sample_rate: samples per second (Hz), in [``MIN_SAMPLE_RATE``, ``MAX_SAMPLE_RATE``].
      action_duration: seconds of one action (the recording's length).
      noise: room-noise RMS, in units of a burst's mean envelope amplitude (>= 0).
      seed: the env's seed (None: fresh OS entropy).
    """

    def __init__(self, sample_rate: int, action_duration: float, noise: float, seed=None):
        if not MIN_SAMPLE_RATE <= int(sample_rate) <= MAX_SAMPLE_RATE:
            raise ValueError(f"microphone sample_rate must be in [{MIN_SAMPLE_RATE}, {MAX_SAMPLE_RATE}] Hz, "
                             f"got {sample_rate!r}")
        if not np.isfinite(noise) or noise < 0:
            raise ValueError(f"microphone noise must be a finite number >= 0, got {noise!r}")
        self.sample_rate = int(sample_rate)
        self.action_duration = float(action_duration)
        self.noise = float(noise)
        self.num_samples = action_samples(self.sample_rate, self.action_duration)
        if self.num_samples < 1:
            raise ValueError(f"microphone: action_duration {action_duration!r} s holds no sample at {sample_rate} Hz")
        self._band = signal.butter(4, BURST_BAND_HZ, btype="bandpass", fs=self.sample_rate, output="sos")
        # white noise of unit variance through the band-pass keeps ~2 B / fs of its power: undo that
        self._band_gain = np.sqrt(self.sample_rate / (2.0 * (BURST_BAND_HZ[1] - BURST_BAND_HZ[0])))
        self._burst_envelope = np.exp(-np.arange(round(BURST_LENGTH_S * self.sample_rate))
                                      / (BURST_DECAY_S * self.sample_rate))
        freqs = np.fft.rfftfreq(self.num_samples, 1.0 / self.sample_rate)
        gain = 1.0 / np.sqrt(np.maximum(freqs, NOISE_CORNER_HZ))
        weights = np.full(freqs.size, 2.0)
        weights[0] = 1.0
        if self.num_samples % 2 == 0:
            weights[-1] = 1.0
        # the variance of irfft(rfft(white) * gain) is sum(weights * gain^2) / N: divide it out
        self._pink_gain = gain / np.sqrt(np.sum(weights * gain ** 2) / self.num_samples)
        self._time = np.arange(self.num_samples) / self.sample_rate
        hum_rms = np.sqrt(sum(a ** 2 for _, a in HUM_HARMONICS) / 2.0)
        self._hum = tuple((k * HUM_HZ, a / hum_rms) for k, a in HUM_HARMONICS)
        self._hum_phases = np.zeros(len(self._hum))
        self._clock = 0.0
        self.reseed(seed)

    def reseed(self, seed=None) -> None:
        """Restart the microphone's random stream from ``seed`` (None: fresh OS entropy)."""
        self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), STREAM]) if seed is not None else None)

    def start(self) -> np.ndarray:
        """A new episode: the hum's phases drawn afresh, its clock at 0. Returns an action's worth of
        zeros (the observation after a reset)."""
        self._hum_phases = self._rng.uniform(0.0, 2.0 * np.pi, len(self._hum))
        self._clock = 0.0
        return self.silence()

    def silence(self) -> np.ndarray:
        """An action's worth of zeros."""
        return np.zeros(self.num_samples, np.float32)

    def room_noise(self) -> np.ndarray:
        """[num_samples] float64: the next action of room noise (pink plus hum) at RMS ``noise``."""
        pink = np.fft.irfft(np.fft.rfft(self._rng.standard_normal(self.num_samples)) * self._pink_gain,
                            self.num_samples)
        time = self._clock + self._time
        hum = sum(a * np.sin(2.0 * np.pi * f * time + p) for (f, a), p in zip(self._hum, self._hum_phases))
        self._clock += self.num_samples / self.sample_rate
        return self.noise * (np.sqrt(1.0 - HUM_SHARE) * pink + np.sqrt(HUM_SHARE) * hum)

    def bursts(self, release_times: Sequence[float]) -> np.ndarray:
        """[num_samples] float64: the release bursts of hooks letting go at ``release_times`` (s from
        the action's start; each with its own jittered amplitude), summed and band-limited."""
        rng = self._rng
        excitation = np.zeros(self.num_samples)
        length = self._burst_envelope.size
        for t in release_times:
            start = int(np.clip(round(float(t) * self.sample_rate), 0, self.num_samples))
            amplitude = np.exp(AMPLITUDE_JITTER * rng.standard_normal() - 0.5 * AMPLITUDE_JITTER ** 2)
            white = rng.standard_normal(length)
            stop = min(start + length, self.num_samples)
            excitation[start:stop] += amplitude * self._burst_envelope[: stop - start] * white[: stop - start]
        if not len(release_times):
            return excitation
        return self._band_gain * signal.sosfilt(self._band, excitation)

    def release_times(self, breaks: Sequence[tuple[int, int]], timestep: float, strip_interval: int) -> np.ndarray:
        """Release time (s) of each hook broken in ``breaks`` (``(step_in_move, count)`` pairs, the
        physics' :attr:`~velcro_rl.envs.physics.VelcroPhysics.hook_breaks`): uniform over the strip
        interval that ended at that step, clipped to the action."""
        times = []
        window = timestep * strip_interval
        for step, count in breaks:
            end = step * timestep
            times.append(end - window * self._rng.uniform(0.0, 1.0, int(count)))
        if not times:
            return np.zeros(0)
        return np.clip(np.concatenate(times), 0.0, self.action_duration)

    def record(self, breaks: Sequence[tuple[int, int]], timestep: float, strip_interval: int) -> np.ndarray:
        """[num_samples] float32: one action's recording, the bursts of ``breaks`` over room noise.

        Args:
          breaks: ``(step_in_move, count)`` of the hooks broken at each strip step of the action.
          timestep: seconds per MuJoCo step.
          strip_interval: MuJoCo steps per strip step.
        """
        noise = self.room_noise()
        sound = self.bursts(self.release_times(breaks, timestep, strip_interval))
        return (noise + sound).astype(np.float32)
