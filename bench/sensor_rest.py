"""Recorded accelerometer noise at rest: the Slam Stick files of ``shared/samples/slamstick``
as a noise source for the verdict's Monte Carlo (``bench/verdict_mc.py``).

What is recorded is a *sensor at rest* (the device on a bench before a 100 Hz shaker
run; the quiet after it lasts under 1 s), not a still arm: no physiological micro-motion
or sway is in it, only the accelerometer's own noise as the product reads it
(:func:`app.analysis.io.accel.read_ide`, then
:func:`app.analysis.accelerometer.resample_accel` to the chain's
:data:`~app.analysis.accelerometer.ACCEL_RATE_HZ`).

1. **At-rest stretches** (:func:`at_rest_stretches`): the file cut into
   :data:`BLOCK_S` blocks; a block is at rest when the standard deviation of every axis
   is at most :data:`REST_RATIO` times that axis's quietest block. A block's standard
   deviation from about 780 samples of Gaussian noise is known to about 1/sqrt(2 N), 2.5 %:
   1.25 is ten such errors above the quietest, while the shaker's ramp doubles it
   within two blocks. Runs of consecutive at-rest blocks of at least :data:`MIN_STRETCH_S`
   (two bootstrap blocks) are kept.
2. **Resampled** to the chain's rate (:func:`rest_noise`), each stretch's samples kept
   with the file's at-rest mean (gravity) taken out.
3. **Records of any length** (:func:`rest_recording`): the longest at-rest stretch is
   about 1.5 s, shorter than one analysed window with its trims (4 s + 2 x 1 s), so no
   window of recorded samples can run through the chain as it was recorded. Records are
   a moving-block bootstrap of the recorded samples: blocks of :data:`BLOCK_BOOT_S`
   drawn at random (start and stretch) from the file's stretches, concatenated, the
   gravity added back, as an :class:`AccelRecording` the chain reads like any other
   (gravity, tremor axis, double integration, band-pass:
   :func:`app.analysis.accelerometer.accelerometer_displacement_mm`). Every sample is a
   recorded one, so the sensor's distribution (quantisation steps, outliers) and every
   correlation within 0.5 s (the spectrum's shape at about 2 Hz resolution, what a
   stretch of 1.25-1.5 s resolves with a few averages) are kept; correlations over
   longer than a block are not, and the blocks of a record come from the same second or
   two of the device's life.

No constant here was chosen on the verdict's outcome: the block lengths and the ratio
are set from the arithmetic above before the Monte Carlo was run.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.analysis.accelerometer import ACCEL_RATE_HZ, resample_accel
from app.analysis.io.accel import read_ide
from app.analysis.recording import AccelRecording

SLAMSTICK_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "samples" / "slamstick"
#: The files used: two devices (Slam Stick X, channel 32 DC MEMS; Slam Stick C). SSX_Data
#: is the first 2.7 s of SSX66115 (the same samples) and XS5E25D40 rests for under 1 s.
REST_FILES = ("SSX66115.IDE", "SSX70065.IDE")
BLOCK_S = 0.25
REST_RATIO = 1.25
MIN_STRETCH_S = 1.0
BLOCK_BOOT_S = 0.5


@dataclass(frozen=True)
class RestNoise:
    """One file's at-rest acceleration at ``fs_hz``: ``stretches`` (each n x 3, m/s², the
    file's at-rest mean removed) and that mean, ``gravity_ms2``."""

    source: str
    fs_hz: float
    stretches: tuple[np.ndarray, ...]
    gravity_ms2: np.ndarray

    @property
    def seconds(self) -> float:
        return sum(x.shape[0] for x in self.stretches) / self.fs_hz


def at_rest_stretches(acc: AccelRecording) -> list[tuple[np.ndarray, np.ndarray]]:
    """The file's at-rest stretches (native samples): ``(times_s, accel_ms2)`` each
    (module doc, step 1)."""
    t, a = np.asarray(acc.times_s), np.asarray(acc.accel_ms2)
    per_block = max(2, int(round(BLOCK_S * acc.rate_hz)))
    n_blocks = a.shape[0] // per_block
    spread = a[: n_blocks * per_block].reshape(n_blocks, per_block, 3).std(axis=1)
    rest = np.all(spread <= REST_RATIO * spread.min(axis=0), axis=1)
    out = []
    start = None
    for i, quiet in enumerate([*rest.tolist(), False]):
        if quiet and start is None:
            start = i
        elif not quiet and start is not None:
            if (i - start) * BLOCK_S >= MIN_STRETCH_S - 1e-9:
                keep = slice(start * per_block, i * per_block)
                out.append((t[keep], a[keep]))
            start = None
    return out


def rest_noise(path: Path, fs_hz: float = ACCEL_RATE_HZ) -> RestNoise:
    """The file's at-rest stretches at the chain's rate (module doc, step 2)."""
    acc = read_ide(path)
    resampled = [resample_accel(AccelRecording(t, a, acc.source), fs_hz)[1]
                 for t, a in at_rest_stretches(acc)]
    if not resampled:
        raise ValueError(f"{path.name}: no at-rest stretch of {MIN_STRETCH_S:g} s")
    gravity = np.concatenate(resampled).mean(axis=0)
    return RestNoise(source=path.name, fs_hz=fs_hz,
                     stretches=tuple(x - gravity for x in resampled), gravity_ms2=gravity)


def rest_sources(fs_hz: float = ACCEL_RATE_HZ) -> list[RestNoise]:
    """:func:`rest_noise` of every file of :data:`REST_FILES`."""
    return [rest_noise(SLAMSTICK_DIR / name, fs_hz) for name in REST_FILES]


def bootstrap_ms2(rng: np.random.Generator, noise: RestNoise, n: int) -> np.ndarray:
    """``n`` samples (n x 3, m/s², gravity left out): recorded blocks of
    :data:`BLOCK_BOOT_S` drawn at random and concatenated (module doc, step 3)."""
    block = int(round(BLOCK_BOOT_S * noise.fs_hz))
    pool = np.concatenate(noise.stretches)
    offsets = np.cumsum([0] + [x.shape[0] for x in noise.stretches])
    starts = np.concatenate([np.arange(o, o + x.shape[0] - block + 1)
                             for o, x in zip(offsets[:-1], noise.stretches, strict=True)])
    picks = rng.choice(starts, size=-(-n // block))
    index = (picks[:, None] + np.arange(block)[None, :]).ravel()[:n]
    return pool[index]


def rest_recording(rng: np.random.Generator, noise: RestNoise, seconds: float
                   ) -> AccelRecording:
    """A record of ``seconds`` at the noise's rate: bootstrapped recorded noise plus the
    file's gravity (module doc, step 3)."""
    n = int(round(seconds * noise.fs_hz))
    return AccelRecording(np.arange(n) / noise.fs_hz,
                          bootstrap_ms2(rng, noise, n) + noise.gravity_ms2,
                          f"bootstrap of {noise.source}")
