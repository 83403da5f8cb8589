"""Phoneme onsets of the talking-head speech against the WAV's energy onsets.

espeak-ng speaks the ten built-in sentences (``pica_mi.synth.speech.BUILTIN_SENTENCES``)
with each voice of the preset (``en-us`` at 160 words a minute, ``en+f3`` at 130), composed
into a clip as the synth composes them (pauses between sentences); every phrase onset (a
phoneme after a pause) is compared with the nearest energy onset of the audio (the 10 ms RMS
envelope rising through -30 dB after 60 ms below it, :mod:`pica_mi.synth.onsets`).

Usage: python benchmarks/onsets.py [--json F]
"""
from __future__ import annotations

import argparse

import numpy as np
from _result import write_result


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    from pica_mi.synth.onsets import onset_errors
    from pica_mi.synth.speech import BUILTIN_SENTENCES, SAMPLE_RATE, compose_clip, speak

    voices = {}
    for voice, rate in (("en-us", 160), ("en+f3", 130)):
        clip = compose_clip([speak(s, voice, rate) for s in BUILTIN_SENTENCES[:10]],
                            np.random.default_rng(0))
        err = 1000 * onset_errors(clip.phonemes, clip.samples, SAMPLE_RATE)
        voices[voice] = {"rate": rate, "phrase_onsets": int(len(err)),
                         "median_ms": float(np.median(err)), "p90_ms": float(np.percentile(err, 90)),
                         "max_ms": float(err.max())}
        print(f"{voice} at {rate}: {len(err)} phrase onsets, median {np.median(err):.1f} ms, "
              f"90th percentile {np.percentile(err, 90):.1f} ms, max {err.max():.1f} ms")
    worst = max(v["median_ms"] for v in voices.values())
    write_result(args.json, "onsets", "phrase onsets vs energy onsets, median error "
                 "(the worse voice)", worst, unit="ms", target="<= 20 ms (median)",
                 voices=voices, sentences=10)


if __name__ == "__main__":
    main()
