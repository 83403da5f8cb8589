"""Speech for the synthetic talking heads: sentences spoken by espeak-ng, with phoneme onsets.

espeak-ng (a system package; ``scripts/setup.sh`` installs it) is called as a library
through :mod:`ctypes`, in a process of its own per sentence
(:mod:`pica_mi.synth._espeak_worker`): ``espeak_Initialize`` in synchronous mode with
phoneme events, a synthesis callback that collects the 16-bit samples and the events,
``espeak_SetVoiceByName`` and ``espeak_SetParameter(espeakRATE)``. Each phoneme event carries the phoneme's mnemonic
(espeak's ASCII phoneme names, e.g. ``h @ l oU``) and the sample at which espeak starts to
synthesize it: the phoneme onsets are exact sample positions in the generated audio, not
estimates. Pauses are the phonemes ``_`` and ``_:``.

Audio is resampled from espeak's 22,050 Hz to :data:`SAMPLE_RATE` (16 kHz, the rate speech
features are computed at) with a polyphase filter (:func:`scipy.signal.resample_poly`, zero
phase: onsets stay where they are). espeak-ng's output depends only on its version, the
text, the voice and the rate, so clips are deterministic.

The library is looked up as ``libespeak-ng.so.1`` (``$PICA_MI_ESPEAK_LIB`` names another
file); where it is missing, :func:`speak` raises :class:`ValueError` with one line saying so.
"""
from __future__ import annotations

import ctypes.util
import json
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["SAMPLE_RATE", "Utterance", "Clip", "speak", "compose_clip", "read_sentences",
           "BUILTIN_SENTENCES", "espeak_library"]

SAMPLE_RATE = 16000
LIBRARY_ENV = "PICA_MI_ESPEAK_LIB"
PAUSES = ("_", "_:", "_!", "_|", "||", "|")

#: Sentences of the built-in script (written for this project): everyday speech covering
#: the English phonemes, bilabials, labiodentals and rounded vowels often, so every viseme
#: of :mod:`pica_mi.synth.visemes` occurs in the training clip.
BUILTIN_SENTENCES = (
    "Good morning, my name is Robin and I will read a few sentences for you.",
    "The quick brown fox jumps over the lazy dog.",
    "Please bring me the blue book from the shelf by the window.",
    "We were watching the boats move slowly across the bay.",
    "She sells fresh fish at the market every Friday morning.",
    "Thank you for your patience, the doctor will see you soon.",
    "A bright yellow balloon floated up above the old church tower.",
    "My father often visits the museum on Thursday afternoons.",
    "Could you show me the shortest way to the train station?",
    "Judge the value of a book by what it teaches, not by its cover.",
    "Five big pumpkins were piled up beside the garden fence.",
    "Over the years the river has carved a deep valley through the rock.",
    "Which of these photos do you think we should choose for the poster?",
    "Open the box carefully, the glasses inside are very fragile.",
    "Ruth usually orders soup and a warm bread roll for lunch.",
    "The pilot announced that we would land in about twenty minutes.",
    "Maybe we can meet at the cafe near the park at noon.",
    "Few people knew how much work went into the music festival.",
    # test sentences (the end of the list): not in the training clip
    "Every autumn the leaves turn red, orange and gold.",
    "He wrote the whole report by hand before the computer arrived.",
    "Bob put the heavy boxes in the back of the van.",
    "Would you like some more coffee, or maybe a cup of tea?",
    "The children were laughing and shouting in the swimming pool.",
    "Move the small mirror a little to the left, please.",
)

_WORKER = Path(__file__).with_name("_espeak_worker.py")


def espeak_library() -> str:
    """The file name of the espeak-ng library to load (``$PICA_MI_ESPEAK_LIB`` or the
    system's ``libespeak-ng.so.1``)."""
    env = os.environ.get(LIBRARY_ENV, "").strip()
    if env:
        return env
    return ctypes.util.find_library("espeak-ng") or "libespeak-ng.so.1"


def _espeak(text: str, voice: str, rate: int) -> tuple[np.ndarray, int, list]:
    """(int16 samples, sample rate, events) of ``text``, spoken in a process of its own
    (:mod:`pica_mi.synth._espeak_worker` says why)."""
    name = espeak_library()
    done = subprocess.run([sys.executable, "-I", str(_WORKER), name, voice, str(int(rate))],
                          input=text.encode("utf-8"), capture_output=True, timeout=120)
    if done.returncode == 3:
        raise ValueError(f"{name}: espeak-ng is not installed (scripts/setup.sh installs it; "
                         "on Debian/Ubuntu: apt-get install espeak-ng)")
    if done.returncode == 4:
        raise ValueError(f"unknown espeak-ng voice {voice!r} (espeak-ng --voices lists "
                         "them, e.g. en-us, en, en-gb-x-rp; a variant is added as en+f3)")
    if done.returncode != 0:
        why = done.stderr.decode("utf-8", "replace").strip().splitlines()
        raise ValueError(f"{name}: espeak-ng could not speak {text[:40]!r} (exit "
                         f"{done.returncode}{': ' + why[-1] if why else ''})")
    header, _, pcm = done.stdout.partition(b"\n")
    info = json.loads(header)
    return np.frombuffer(pcm, "<i2").copy(), int(info["rate"]), info["events"]


@dataclass
class Utterance:
    """One sentence spoken: ``samples`` float32 in [-1, 1] at :data:`SAMPLE_RATE`,
    ``phonemes`` [(espeak mnemonic, onset s)] in order, ``words`` [(word, onset s)]."""

    text: str
    voice: str
    rate: int
    samples: np.ndarray
    phonemes: list
    words: list = field(default_factory=list)

    @property
    def duration(self) -> float:
        return len(self.samples) / SAMPLE_RATE


def speak(text: str, voice: str = "en-us", rate: int = 160) -> Utterance:
    """``text`` spoken by espeak-ng's ``voice`` (a voice name such as ``en-us``, ``en``,
    ``en-gb-x-rp``, optionally with a variant: ``en+f3``) at ``rate`` words per minute."""
    from scipy.signal import resample_poly

    text = " ".join(str(text).split())
    if not text:
        raise ValueError("speak: empty text")
    if not 80 <= int(rate) <= 450:
        raise ValueError(f"speech rate {rate} is outside espeak-ng's 80-450 words per minute")
    pcm, native, evs = _espeak(text, voice, int(rate))
    data = text.encode("utf-8")
    g = np.gcd(SAMPLE_RATE, native)
    samples = resample_poly(pcm.astype(np.float64) / 32768.0, SAMPLE_RATE // g, native // g)
    samples = np.clip(samples, -1.0, 1.0).astype(np.float32)
    phonemes, words = [], []
    for ev in evs:
        t = ev[1] / native
        if ev[0] == "phoneme":
            if phonemes and phonemes[-1][0] == ev[2] and ev[2] in PAUSES and \
                    abs(phonemes[-1][1] - t) < 1e-9:
                continue
            phonemes.append((ev[2], round(t, 6)))
        else:
            start = max(ev[2] - 1, 0)  # 1-based character position
            word = data[start:start + ev[3]].decode("utf-8", "replace")
            words.append((word, round(t, 6)))
    return Utterance(text=text, voice=voice, rate=int(rate), samples=samples,
                     phonemes=phonemes, words=words)


@dataclass
class Clip:
    """Sentences spoken one after the other with pauses between them: ``samples`` at
    :data:`SAMPLE_RATE`, ``phonemes`` [(mnemonic, onset s)] on the clip's time line,
    ``sentences`` [{text, start, end}] (s)."""

    voice: str
    rate: int
    samples: np.ndarray
    phonemes: list
    sentences: list
    words: list

    @property
    def duration(self) -> float:
        return len(self.samples) / SAMPLE_RATE


def compose_clip(utterances, rng, lead: float = 0.4, gap: tuple[float, float] = (0.35, 0.8),
                 tail: float = 0.4, frame_rate: float = 25.0) -> Clip:
    """One clip of ``utterances`` (same voice): ``lead`` s of silence, the sentences with a
    pause drawn from ``gap`` (s, uniform, by ``rng``) between them, ``tail`` s of silence;
    the clip is padded with silence to a whole number of video frames at ``frame_rate``.
    Silences are a faint noise floor (-70 dB), not digital zero, as a microphone records."""
    utterances = list(utterances)
    if not utterances:
        raise ValueError("a clip needs at least one sentence")
    pieces, phonemes, sentences, words = [], [], [], []
    t = 0.0

    def silence(seconds):
        n = int(round(seconds * SAMPLE_RATE))
        pieces.append(np.zeros(n, np.float32))
        return n / SAMPLE_RATE

    t += silence(lead)
    for k, u in enumerate(utterances):
        if k:
            t += silence(rng.uniform(*gap))
        start = t
        pieces.append(u.samples)
        phonemes += [(p, round(start + s, 6)) for p, s in u.phonemes]
        words += [(w, round(start + s, 6)) for w, s in u.words]
        t += u.duration
        sentences.append({"text": u.text, "start": round(start, 6), "end": round(t, 6)})
    t += silence(tail)
    per_frame = SAMPLE_RATE / frame_rate
    n = sum(len(p) for p in pieces)
    total = int(np.ceil(np.ceil(n / per_frame - 1e-9) * per_frame))
    pieces.append(np.zeros(total - n, np.float32))
    samples = np.concatenate(pieces)
    noise = np.random.default_rng(rng.integers(1 << 31)).normal(0, 10 ** (-70 / 20),
                                                               len(samples))
    samples = np.clip(samples + noise.astype(np.float32), -1, 1).astype(np.float32)
    return Clip(voice=utterances[0].voice, rate=utterances[0].rate, samples=samples,
                phonemes=phonemes, sentences=sentences, words=words)


def read_sentences(path: str | os.PathLike) -> list[str]:
    """Sentences of a text file, one a line (blank lines and lines starting with ``#``
    skipped). A missing or unreadable file, or one without a sentence, raises ValueError
    naming it."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"{path}: sentence file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the sentence file ({exc})") from None
    lines = [" ".join(line.split()) for line in text.splitlines()]
    sentences = [line for line in lines if line and not line.startswith("#")]
    if not sentences:
        raise ValueError(f"{path}: the sentence file has no sentence (one a line)")
    return sentences
