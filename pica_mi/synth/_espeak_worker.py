"""Speaks one text with espeak-ng in a process of its own (run as a script by
:mod:`pica_mi.synth.speech`; it imports nothing but the standard library).

espeak-ng keeps synthesis state from one utterance to the next within a process (the same
sentence spoken twice differs), and cannot be restarted in it; a fresh process per
utterance makes every utterance depend on its text, voice and rate only.

argv: library, voice, rate; the UTF-8 text on stdin. stdout: one JSON line
``{"rate": Hz, "events": [[kind, sample, value, (length)]...]}`` then the 16-bit samples.
Exit status 3: the library is missing; 4: unknown voice; 5: espeak-ng failed.
"""
import ctypes
import json
import sys


class _EventId(ctypes.Union):
    _fields_ = [("number", ctypes.c_int), ("name", ctypes.c_char_p),
                ("string", ctypes.c_char * 8)]


class _Event(ctypes.Structure):
    _fields_ = [("type", ctypes.c_int), ("unique_identifier", ctypes.c_uint),
                ("text_position", ctypes.c_int), ("length", ctypes.c_int),
                ("audio_position", ctypes.c_int), ("sample", ctypes.c_int),
                ("user_data", ctypes.c_void_p), ("id", _EventId)]


def main() -> int:
    library, voice, rate = sys.argv[1], sys.argv[2], int(sys.argv[3])
    text = sys.stdin.buffer.read()
    try:
        lib = ctypes.CDLL(library)
    except OSError:
        return 3
    lib.espeak_Initialize.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
    lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
    lib.espeak_SetParameter.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int]
    lib.espeak_Synth.argtypes = [ctypes.c_char_p, ctypes.c_size_t, ctypes.c_uint, ctypes.c_int,
                                 ctypes.c_uint, ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p]
    # synchronous output, phoneme events, do not exit() on missing data
    native = lib.espeak_Initialize(2, 0, None, 0x0001 | 0x8000)
    if native <= 0:
        return 5
    chunks, events = [], []

    def collect(wav, n, ev):
        if n > 0:
            chunks.append(ctypes.string_at(wav, 2 * n))
        i = 0
        while ev[i].type != 0:
            e = ev[i]
            if e.type == 7:  # phoneme
                events.append(["phoneme", e.sample, e.id.string.decode("ascii", "replace")])
            elif e.type == 1:  # word
                events.append(["word", e.sample, e.text_position, e.length])
            i += 1
        return 0

    callback = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int,
                                ctypes.POINTER(_Event))(collect)
    lib.espeak_SetSynthCallback(callback)
    if lib.espeak_SetVoiceByName(voice.encode("utf-8")) != 0:
        return 4
    lib.espeak_SetParameter(1, rate, 0)  # espeakRATE
    # position type POS_CHARACTER, flags espeakCHARS_UTF8 | espeakENDPAUSE
    if lib.espeak_Synth(text, len(text) + 1, 0, 1, 0, 0x1 | 0x1000, None, None) != 0:
        return 5
    lib.espeak_Synchronize()
    out = sys.stdout.buffer
    out.write(json.dumps({"rate": native, "events": events}).encode("utf-8") + b"\n")
    out.write(b"".join(chunks))
    out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
