"""Synthetic capture presets: what is captured (identities, expression segments, cameras)."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

#: Expression segments of a capture script, named like Multiface's: segment -> peak weights.
PICA_SEGMENTS: dict[str, dict[str, float]] = {
    "E001_neutral": {},
    "E002_jaw_open": {"jawOpen": 0.9},
    "E003_smile": {"mouthSmile_L": 0.9, "mouthSmile_R": 0.9},
    "E004_blink": {"eyeBlink_L": 1.0, "eyeBlink_R": 1.0},
    "E005_brows_up": {"browInnerUp": 0.9, "browOuterUp_L": 0.8, "browOuterUp_R": 0.8},
    "E006_smile_open": {"mouthSmile_L": 0.7, "mouthSmile_R": 0.7, "jawOpen": 0.5},
    "E007_wink_left": {"eyeBlink_L": 1.0, "mouthSmile_L": 0.5},
    "E008_surprise": {"jawOpen": 0.6, "browInnerUp": 1.0, "browOuterUp_L": 1.0,
                      "browOuterUp_R": 1.0},
}

PVA_SEGMENTS = {k: PICA_SEGMENTS[k] for k in ("E001_neutral", "E002_jaw_open", "E003_smile")}


def prior_segments() -> dict[str, dict[str, float]]:
    """The ``prior`` preset's twelve expressions, in ICT-FaceKit blendshape names: neutral,
    five visemes (the talking-head table's weights at their peak: ``aa``, ``ou``, ``E``,
    ``PP``, ``FF``), smile, open smile, blink, brows up, frown and surprise."""
    from pica_mi.synth.visemes import VISEME_WEIGHTS

    both = lambda name, w: {f"{name}_L": w, f"{name}_R": w}  # noqa: E731
    return {
        "E001_neutral": {},
        "V001_aa": dict(VISEME_WEIGHTS["aa"]),
        "V002_ou": dict(VISEME_WEIGHTS["ou"]),
        "V003_E": dict(VISEME_WEIGHTS["E"]),
        "V004_PP": dict(VISEME_WEIGHTS["PP"]),
        "V005_FF": dict(VISEME_WEIGHTS["FF"]),
        "E002_smile": both("mouthSmile", 0.9),
        "E003_smile_open": {**both("mouthSmile", 0.7), "jawOpen": 0.45},
        "E004_blink": both("eyeBlink", 1.0),
        "E005_brows_up": {**both("browInnerUp", 0.9), **both("browOuterUp", 0.8)},
        "E006_frown": {**both("browDown", 0.9), **both("mouthFrown", 0.6)},
        "E007_surprise": {"jawOpen": 0.55, **both("browInnerUp", 1.0),
                          **both("browOuterUp", 1.0), **both("eyeWide", 0.6)},
    }


#: how the ``pva`` preset draws people on a scanned head model (``--head ict``): every identity
#: mode at its natural scale, head sizes with a 4 % spread, hair volumes, beards with volume and
#: glasses on a third of the people
REALISTIC_PEOPLE = {"identity_modes": 0, "identity_sigma": 1.0, "head_size_sd": 0.04,
                    "hair_volume": True, "beard_volume": True, "glasses": 1 / 3}


@dataclass
class SynthConfig:
    """Everything that determines a synthetic capture (stored in its manifest)."""

    preset: str = "pica"
    head: str = "procedural"  # "procedural" or a path to an ICT-FaceKit npz/folder
    n_cameras: int = 40
    width: int = 128
    height: int = 128
    spp: int = 64
    n_identities: int = 1
    segments: dict = field(default_factory=lambda: dict(PICA_SEGMENTS))
    frames_per_segment: int = 3
    albedo_size: int = 256
    unwrap_size: int = 256
    coarse_vertices: int = 2000
    head_motion_deg: float = 4.0
    head_motion_mm: float = 4.0
    cap_deg: float = 70.0  # the camera dome's half-angle around the face's front
    monocular: bool = False
    styles: bool = False  # per-person facial hair, fringes, make-up, skin marks
    hair_volume: bool = False  # per-person hair shells over the scalp (pica_mi.synth.hair)
    beard_volume: bool = False  # facial hair (a style) stands off the skin (pica_mi.synth.hair)
    glasses: float = 0.0  # the share of people wearing glasses (pica_mi.synth.glasses)
    identity_modes: int = 12  # identity modes drawn per person (0: all of the head model's)
    identity_sigma: float = 0.9  # their standard deviation (1: a model's natural scale)
    head_size_sd: float = 0.0  # relative standard deviation of a person's head size
    backdrop: str = "per-camera"  # "shared": one evenly lit stage wall seen by every camera
    plates: str = "linear"  # "observed": plates through the camera's colour, as recorded
    seed: int = 0
    # talking-head preset (pica_mi.synth.talking_head): speech clips, one camera, off-views
    talking_head: bool = False
    fps: float = 25.0
    voice: str = "en-us"  # espeak-ng voice of the training clip and the first test clips
    rate: int = 160  # words per minute
    test_voice: str = "en+f3"  # the last test clip's voice and rate
    test_rate: int = 130
    sentences: str | None = None  # a text file, one sentence a line; None: the built-in script
    train_seconds: float = 30.0
    test_clips: int = 3
    test_seconds: float = 3.0
    offview_every: int = 4  # every k-th test frame is also rendered from the off-view cameras
    turn_deg: float = 15.0  # the occasional larger head turn: 2/3 to 4/3 of this, in yaw

    def to_json(self) -> dict:
        return asdict(self)

    def update_people(self, settings: dict) -> None:
        for k, v in settings.items():
            setattr(self, k, v)

    @classmethod
    def from_json(cls, data: dict) -> SynthConfig:
        return cls(**{f.name: data[f.name] for f in fields(cls) if f.name in data})


def preset(name: str, **overrides) -> SynthConfig:
    """``pica`` (one person, 8 expression segments, 40 cameras), ``pva`` (several people, a
    few expressions each, with per-person styles: :mod:`pica_mi.synth.styles`; hair volumes,
    :mod:`pica_mi.synth.hair`, are an option), ``monocular``
    (one moving camera, a talking-head sequence), ``talking-head`` (the ICT-FaceKit head
    speaking espeak-ng sentences to one camera, 25 fps, a training clip and test clips with
    off-view ground truth: :mod:`pica_mi.synth.talking_head`), ``prior`` (the generative
    prior's corpus: 32 ICT-FaceKit people with styles and hair volumes, twelve expressions
    each (:func:`prior_segments`), 12 cameras within 40 degrees of the front)."""
    if name == "pica":
        cfg = SynthConfig(preset="pica")
    elif name == "pva":
        cfg = SynthConfig(preset="pva", n_identities=8, segments=dict(PVA_SEGMENTS),
                          frames_per_segment=1, styles=True, backdrop="shared",
                          plates="observed")
        if overrides.get("head") not in (None, "procedural"):
            # a scanned head model: people as different as its identity space allows
            cfg.update_people(REALISTIC_PEOPLE)
    elif name == "monocular":
        cfg = SynthConfig(preset="monocular", n_cameras=1, monocular=True,
                          segments={"S001_talking": {}}, frames_per_segment=48,
                          head_motion_deg=6.0)
    elif name == "talking-head":
        cfg = SynthConfig(preset="talking-head", head="ict", n_cameras=1, monocular=True,
                          talking_head=True, width=256, height=256, spp=4, segments={},
                          frames_per_segment=1, head_motion_deg=3.0, head_motion_mm=3.0)
    elif name == "prior":
        cfg = SynthConfig(preset="prior", head="ict", n_identities=32, n_cameras=12,
                          cap_deg=40.0, segments=prior_segments(), frames_per_segment=1,
                          styles=True, hair_volume=True, spp=16, head_motion_deg=3.0)
    else:
        raise ValueError(f"unknown synth preset '{name}'; choose pica, pva, monocular, "
                         "talking-head or prior")
    for k, v in overrides.items():
        if v is None:
            continue
        if not hasattr(cfg, k):
            raise ValueError(f"unknown synth option '{k}'")
        setattr(cfg, k, v)
    return cfg
