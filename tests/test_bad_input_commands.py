"""Every command of the README's command table, fed each kind of bad input and bad output
location it takes: exit status 2, exactly one ``pica-mi: error:`` line that names the file,
camera or option at fault, no traceback, and every file already on disk byte-identical (no
file added, changed or removed anywhere in the test's world).

The table :data:`COMMANDS` maps a command to its cases; a new command joins with one entry.
Each case is ``(label, argv, needle)``: ``argv`` and ``needle`` are format strings over the
world's paths (:class:`World`)."""
from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest


@dataclass(frozen=True)
class World:
    root: Path        # everything below is snapshotted around each case
    capture: Path     # a tiny PiCA capture
    corpus: Path      # a tiny PVA corpus
    pica: Path        # a fitted PiCA run
    pva: Path         # a fitted PVA run
    broken: Path      # a PiCA run whose pica.json is not JSON
    nockpt: Path      # a PiCA run without checkpoints
    other: Path       # a capture with other cameras than the PiCA run's
    plain: Path       # a plain file
    full: Path        # a non-empty folder
    empty: Path       # an empty folder
    missing: Path     # a path that does not exist
    pose8: Path       # a head-pose text file of 2 rows (8 numbers)
    pose_image: Path  # a conditioning image of the PVA corpus
    pose_camera: str  # its camera
    noface: Path      # a short video of noise (no face), with no audio
    empty_video: Path  # a 0-byte .mp4
    prior: Path       # a tiny untrained prior (prior.json + generator.pt)

    def fill(self, text: str) -> str:
        return text.format(**{k: str(v) for k, v in self.__dict__.items()})


COMMANDS: dict[str, list[tuple[str, list[str], str]]] = {
    "synth": [
        ("out is a file", ["synth", "--out", "{plain}"], "{plain}"),
        ("out under a file", ["synth", "--out", "{plain}/sub"], "{plain}"),
        ("out not empty", ["synth", "--out", "{full}"], "{full}"),
        ("size 0", ["synth", "--out", "{missing}", "--size", "0"], "--size"),
        ("identities 0", ["synth", "--out", "{missing}", "--preset", "pva", "--identities",
                          "0"], "--identities"),
        ("jobs 0", ["synth", "--out", "{missing}", "--jobs", "0"], "--jobs"),
        ("missing head", ["synth", "--out", "{missing}", "--head", "{missing}.npz"],
         "{missing}.npz"),
        ("talking-head: sentences missing", ["synth", "--preset", "talking-head", "--out",
                                             "{missing}", "--sentences", "{missing}.txt"],
         "{missing}.txt"),
        ("talking-head: sentences not text", ["synth", "--preset", "talking-head", "--out",
                                              "{missing}", "--sentences", "{empty}"],
         "{empty}"),
        ("talking-head: test clips -1", ["synth", "--preset", "talking-head", "--out",
                                         "{missing}", "--test-clips", "-1"], "--test-clips"),
        ("talking-head option elsewhere", ["synth", "--out", "{missing}", "--rate", "150"],
         "--rate"),
    ],
    "track": [
        ("missing video", ["track", "{missing}.mp4", "--out", "{missing}"], "{missing}.mp4"),
        ("not a video", ["track", "{plain}", "--out", "{missing}"], "{plain}"),
        ("zero-length video", ["track", "{empty_video}", "--out", "{missing}"],
         "{empty_video}"),
        ("no face", ["track", "{noface}", "--out", "{missing}", "--quiet"], "{noface}"),
        ("focal 0", ["track", "{noface}", "--out", "{missing}", "--focal", "0"], "--focal"),
        ("smooth -1", ["track", "{noface}", "--out", "{missing}", "--smooth", "-1"],
         "--smooth"),
        ("out not empty", ["track", "{noface}", "--out", "{full}"], "{full}"),
        ("out is a file", ["track", "{noface}", "--out", "{plain}"], "{plain}"),
    ],
    "info": [
        ("missing", ["info", "{missing}"], "{missing}"),
        ("empty folder", ["info", "{empty}"], "{empty}"),
        ("a plain file", ["info", "{plain}"], "{plain}"),
    ],
    "prepare": [
        ("missing", ["prepare", "{missing}"], "{missing}"),
        ("empty folder", ["prepare", "{empty}"], "{empty}"),
        ("band 0", ["prepare", "{capture}", "--band", "0"], "--band"),
        ("dilate -1", ["prepare", "{capture}", "--dilate", "-1"], "--dilate"),
        ("plate frames 0", ["prepare", "{capture}", "--plate-frames", "0"], "--plate-frames"),
        ("nothing to prepare", ["prepare", "{capture}", "--no-masks", "--no-backgrounds"],
         "--no-masks"),
    ],
    "render capture": [
        ("missing capture", ["render", "{missing}", "--out", "{missing}_out"], "{missing}"),
        ("unknown camera", ["render", "{capture}", "--camera", "nope", "--out", "{missing}"],
         "nope"),
        ("fps 0", ["render", "{capture}", "--orbit", "2", "--fps", "0", "--out", "{missing}"],
         "--fps"),
        ("orbit 0", ["render", "{capture}", "--orbit", "0", "--out", "{missing}"], "--orbit"),
        ("size -8", ["render", "{capture}", "--orbit", "2", "--size", "-8", "--out",
                     "{missing}"], "--size"),
        ("bad format", ["render", "{capture}", "--formats", "png,tiff", "--out", "{missing}"],
         "tiff"),
        ("out is a file", ["render", "{capture}", "--out", "{plain}"], "{plain}"),
        ("out under a file", ["render", "{capture}", "--out", "{plain}/x"], "{plain}"),
    ],
    "assets import-ict": [
        ("missing input", ["assets", "import-ict", "{missing}", "--out", "{missing}.npz"],
         "{missing}"),
        ("out is a folder", ["assets", "import-ict", "{empty}", "--out", "{full}"], "{empty}"),
    ],
    "assets lpips": [
        ("from a missing folder", ["assets", "lpips", "--from", "{missing}", "--cache",
                                   "{missing}_cache"], "{missing}"),
        ("cache is a file", ["assets", "lpips", "--cache", "{plain}"], "{plain}"),
    ],
    "fit pica": [
        ("no capture", ["fit", "pica", "--out", "{missing}"], "--capture"),
        ("capture missing", ["fit", "pica", "--capture", "{missing}", "--out", "{missing}_r"],
         "{missing}"),
        ("capture empty", ["fit", "pica", "--capture", "{empty}", "--out", "{missing}"],
         "{empty}"),
        ("out is a file", ["fit", "pica", "--capture", "{capture}", "--out", "{plain}"],
         "{plain}"),
        ("out not empty", ["fit", "pica", "--capture", "{capture}", "--out", "{full}"],
         "{full}"),
        ("iters 0", ["fit", "pica", "--capture", "{capture}", "--out", "{missing}",
                     "--iters", "0"], "iters"),
        ("batch -1", ["fit", "pica", "--capture", "{capture}", "--out", "{missing}",
                      "--batch", "-1"], "batch_size"),
        ("keep-checkpoints 0", ["fit", "pica", "--capture", "{capture}", "--out", "{missing}",
                                "--keep-checkpoints", "0"], "keep_checkpoints"),
        ("checkpoint-every 0", ["fit", "pica", "--capture", "{capture}", "--out", "{missing}",
                                "--checkpoint-every", "0"], "checkpoint_every"),
        ("threads 0", ["fit", "pica", "--capture", "{capture}", "--out", "{missing}",
                       "--threads", "0"], "--threads"),
        ("time schedule, no time", ["fit", "pica", "--capture", "{capture}", "--out",
                                    "{missing}", "--lr-schedule", "time"], "needs max_minutes"),
        ("resume nothing", ["fit", "pica", "--out", "{empty}", "--resume"], "{empty}"),
        ("camera split not JSON", ["fit", "pica", "--capture", "{capture}", "--out",
                                   "{missing}", "--heldout-cameras-from", "{plain}"],
         "{plain}"),
        ("camera split missing", ["fit", "pica", "--capture", "{capture}", "--out",
                                  "{missing}", "--heldout-cameras-from", "{missing}.json"],
         "{missing}.json"),
        ("size 3", ["fit", "pica", "--capture", "{capture}", "--out", "{missing}", "--size",
                    "3"], "size"),
        ("resume other capture", ["fit", "pica", "--out", "{pica}", "--resume", "--capture",
                                  "{other}"], "not the data the run was fitted to"),
    ],
    "eval": [
        ("missing run", ["eval", "{missing}", "--split", "train", "--out", "{missing}.json"],
         "{missing}"),
        ("masks from a missing capture", ["eval", "{pica}", "--split", "heldout-cameras",
                                          "--out", "{missing}.json", "--masks-from",
                                          "{missing}"], "{missing}"),
        ("masks from other cameras", ["eval", "{pica}", "--split", "heldout-cameras", "--out",
                                      "{missing}.json", "--masks-from", "{other}"],
         "--masks-from"),
        ("run file not JSON", ["eval", "{broken}", "--split", "train", "--out",
                               "{missing}.json"], "{broken}"),
        ("no good checkpoint", ["eval", "{nockpt}", "--split", "train", "--out",
                                "{missing}.json"], "{nockpt}"),
        ("unknown split", ["eval", "{pica}", "--split", "bogus", "--out", "{missing}.json"],
         "bogus"),
        ("views on a PiCA run", ["eval", "{pica}", "--split", "train", "--views", "0",
                                 "--out", "{missing}.json"], "--views"),
        ("max-images 0", ["eval", "{pica}", "--split", "train", "--max-images", "0",
                          "--out", "{missing}.json"], "--max-images"),
        ("out is a folder", ["eval", "{pica}", "--split", "train", "--out", "{full}"],
         "{full}"),
        ("other capture", ["eval", "{pica}", "--split", "train", "--capture", "{other}",
                           "--out", "{missing}.json"], "not the data the run was fitted to"),
        ("pva views 0", ["eval", "{pva}", "--split", "unseen-identities", "--views", "0",
                         "--out", "{missing}.json"], "--views"),
        ("pva views above the pool", ["eval", "{pva}", "--split", "unseen-identities",
                                      "--views", "99", "--out", "{missing}.json"], "--views 99"),
        ("pva samples 0", ["eval", "{pva}", "--split", "train", "--samples", "0",
                           "--out", "{missing}.json"], "--samples"),
        ("pva capture option", ["eval", "{pva}", "--split", "train", "--capture",
                                "{capture}", "--out", "{missing}.json"], "--capture"),
    ],
    "render run": [
        ("unknown camera", ["render", "{pica}", "--camera", "nope", "--out", "{missing}"],
         "nope"),
        ("unknown frame", ["render", "{pica}", "--segment", "nope", "--out", "{missing}"],
         "nope"),
        ("fps 0", ["render", "{pica}", "--orbit", "2", "--fps", "0", "--out", "{missing}"],
         "--fps"),
        ("steps 1", ["render", "{pica}", "--steps", "1", "--out", "{missing}"], "--steps"),
        ("out is a file", ["render", "{pica}", "--out", "{plain}"], "{plain}"),
        ("no good checkpoint", ["render", "{nockpt}", "--out", "{missing}"], "{nockpt}"),
    ],
    "fit pva": [
        ("no corpus", ["fit", "pva", "--out", "{missing}"], "--corpus"),
        ("size 3", ["fit", "pva", "--corpus", "{corpus}", "--out", "{missing}", "--size", "3"],
         "size"),
        ("a capture, not a corpus", ["fit", "pva", "--corpus", "{capture}", "--out",
                                     "{missing}"], "{capture}"),
        ("hidden 0", ["fit", "pva", "--corpus", "{corpus}", "--out", "{missing}",
                      "--hidden", "0"], "--hidden"),
        ("frequencies 0", ["fit", "pva", "--corpus", "{corpus}", "--out", "{missing}",
                           "--frequencies", "0"], "--frequencies"),
        ("iters 0", ["fit", "pva", "--corpus", "{corpus}", "--out", "{missing}",
                     "--iters", "0"], "iters"),
        ("code size 0", ["fit", "pva", "--corpus", "{corpus}", "--out", "{missing}",
                         "--model", "cnerf", "--code-size", "0"], "code_size"),
        ("rest without splits", ["fit", "pva", "--corpus", "{corpus}", "--out", "{missing}",
                                 "--train-on-rest"], "--splits-from"),
        ("splits-from missing", ["fit", "pva", "--corpus", "{corpus}", "--out", "{missing}",
                                 "--splits-from", "{missing}.json"], "{missing}.json"),
        ("out not empty", ["fit", "pva", "--corpus", "{corpus}", "--out", "{full}"],
         "{full}"),
    ],
    "fit prior": [
        ("no corpus", ["fit", "prior", "--out", "{missing}"], "--corpus"),
        ("a capture, not a corpus", ["fit", "prior", "--corpus", "{capture}", "--out",
                                     "{missing}"], "{capture}"),
        ("plane resolution 12", ["fit", "prior", "--corpus", "{corpus}", "--out", "{missing}",
                                 "--plane-resolution", "12"], "power of two"),
        ("batch 0", ["fit", "prior", "--corpus", "{corpus}", "--out", "{missing}",
                     "--batch", "0"], "batch"),
        ("all people held out", ["fit", "prior", "--corpus", "{corpus}", "--out", "{missing}",
                                 "--heldout-identities", "9"], "hold out"),
        ("more people to train than left", ["fit", "prior", "--corpus", "{corpus}", "--out",
                                            "{missing}", "--heldout-identities", "1",
                                            "--train-identities", "9"],
         "--train-identities 9"),
        ("out not empty", ["fit", "prior", "--corpus", "{corpus}", "--out", "{full}"],
         "{full}"),
    ],
    "fit monocular": [
        ("no video", ["fit", "monocular", "--out", "{missing}"], "--video"),
        ("no prior", ["fit", "monocular", "--video", "{capture}", "--out", "{missing}"],
         "--prior"),
        ("not a prior", ["fit", "monocular", "--video", "{capture}", "--prior", "{empty}",
                         "--out", "{missing}"], "{empty}"),
        ("a PVA run, not a prior", ["fit", "monocular", "--video", "{capture}", "--prior",
                                    "{pva}", "--out", "{missing}"], "{pva}"),
        ("a corpus, not a video", ["fit", "monocular", "--video", "{corpus}", "--prior",
                                   "{prior}", "--out", "{missing}"], "{corpus}"),
        ("k 0", ["fit", "monocular", "--video", "{capture}", "--prior", "{prior}", "--k", "0",
                 "--out", "{missing}"], "k must be"),
        ("encoder size 24", ["fit", "monocular", "--video", "{capture}", "--prior", "{prior}",
                             "--encoder-size", "24", "--out", "{missing}"], "power of two"),
        ("audio driver, video without sound", ["fit", "monocular", "--video", "{capture}",
                                               "--prior", "{prior}", "--driver", "audio",
                                               "--out", "{missing}"], "audio"),
        ("train frames -1", ["fit", "monocular", "--video", "{capture}", "--prior",
                             "{prior}", "--train-frames", "-1", "--out", "{missing}"],
         "train_frames"),
        ("plane refinement, generator frozen", ["fit", "monocular", "--video", "{capture}",
                                                "--prior", "{prior}", "--plane-refine", "2",
                                                "--finetune-from", "-1", "--out", "{missing}"],
         "plane_refine trains with the generator"),
        ("out not empty", ["fit", "monocular", "--video", "{capture}", "--prior", "{prior}",
                           "--out", "{full}"], "{full}"),
    ],
    "reenact": [
        ("not a run", ["reenact", "{empty}", "--driver-input", "{plain}", "--out",
                       "{missing}"], "not a fit monocular run"),
        ("a PVA run", ["reenact", "{pva}", "--driver-input", "{plain}", "--out", "{missing}"],
         "not a fit monocular run"),
        ("bad format", ["reenact", "{empty}", "--driver-input", "{plain}", "--formats", "tiff",
                        "--out", "{missing}"], "tiff"),
        ("out is a file", ["reenact", "{empty}", "--driver-input", "{plain}", "--out",
                           "{plain}"], "{plain}"),
        ("max frames 0", ["reenact", "{empty}", "--driver-input", "{plain}", "--max-frames",
                          "0", "--out", "{missing}"], "--max-frames"),
    ],
    "invert": [
        ("not a prior", ["invert", "{empty}", "--images", "{plain}", "--cameras", "x",
                         "--out", "{missing}"], "{empty}"),
        ("a PVA run, not a prior", ["invert", "{pva}", "--images", "{pose_image}",
                                    "--cameras", "{pose_camera}", "--out", "{missing}"],
         "{pva}"),
        ("more images than cameras", ["invert", "{empty}", "--images", "{plain}", "{plain}",
                                      "--cameras", "x", "--out", "{missing}"], "--cameras"),
        ("steps -1", ["invert", "{empty}", "--images", "{plain}", "--cameras", "x",
                      "--steps", "-1", "--out", "{missing}"], "steps"),
        ("out is a file", ["invert", "{empty}", "--images", "{plain}", "--cameras", "x",
                           "--out", "{plain}"], "{plain}"),
    ],
    "report prior": [
        ("not a prior", ["report", "prior", "{empty}", "--out", "{missing}"], "{empty}"),
        ("a PVA run, not a prior", ["report", "prior", "{pva}", "--out", "{missing}"],
         "{pva}"),
        ("views 0", ["report", "prior", "{empty}", "--views", "0", "--out", "{missing}"],
         "--views"),
        ("steps -1", ["report", "prior", "{empty}", "--steps", "-1", "--out", "{missing}"],
         "steps"),
        ("threads 0", ["report", "prior", "{empty}", "--threads", "0", "--out", "{missing}"],
         "--threads"),
        ("out is a file", ["report", "prior", "{empty}", "--out", "{plain}"], "{plain}"),
    ],
    "render prior": [
        ("not a run", ["render", "prior", "{empty}", "--out", "{missing}"], "{empty}"),
        ("random 0", ["render", "prior", "{empty}", "--random", "0", "--out", "{missing}"],
         "--random"),
    ],
    "render pva": [
        ("not a run", ["render", "pva", "{empty}", "--out", "{missing}"], "{empty}"),
        ("inputs without cameras", ["render", "pva", "{pva}", "--inputs", "{plain}",
                                    "--out", "{missing}"], "--cameras"),
        ("unknown identity", ["render", "pva", "{pva}", "--identity", "nobody", "--out",
                              "{missing}"], "nobody"),
        ("views 0", ["render", "pva", "{pva}", "--views", "0", "--out", "{missing}"],
         "--views"),
        ("head pose of 2 rows", ["render", "pva", "{pva}", "--inputs", "{pose_image}",
                                 "--cameras", "{pose_camera}", "--head-pose", "{pose8}",
                                 "--out", "{missing}"], "{pose8}"),
        ("unknown camera", ["render", "pva", "{pva}", "--camera", "nope", "--out",
                            "{missing}"], "nope"),
    ],
    "report pva": [
        ("not a run", ["report", "pva", "{empty}", "--out", "{missing}"], "{empty}"),
        ("bad samples", ["report", "pva", "a={pva}@x", "--out", "{missing}"], "@"),
        ("label twice", ["report", "pva", "a={pva}", "a={pva}", "--out", "{missing}"],
         "'a'"),
        ("views 0", ["report", "pva", "{pva}", "--views", "0", "--out", "{missing}"],
         "view counts"),
        ("threads 0", ["report", "pva", "{pva}", "--threads", "0", "--out", "{missing}"],
         "--threads"),
        ("out is a file", ["report", "pva", "{pva}", "--out", "{plain}"], "{plain}"),
    ],
}

CASES = [(command, *case) for command, cases in COMMANDS.items() for case in cases]


def _snapshot(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)) + ("/" if p.is_dir() else ""):
            hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else ""
            for p in sorted(root.rglob("*"))}


@pytest.fixture(scope="module")
def world(tmp_path_factory, variant_name) -> World:
    from pica_mi import methods
    from pica_mi.cli.main import main

    root = tmp_path_factory.mktemp("world")
    made = tmp_path_factory.mktemp("made")
    pica_ex = methods.get("pica").example(made / "p")
    pva_ex = methods.get("pva").example(made / "v")
    capture = Path(shutil.copytree(pica_ex["data"], root / "capture"))
    corpus = Path(shutil.copytree(pva_ex["data"], root / "corpus"))
    for name, data, ex in (("pica", capture, pica_ex), ("pva", corpus, pva_ex)):
        spec = methods.get(name)
        assert main(["fit", name, f"--{spec.data_option}", str(data), "--out",
                     str(root / name), "--quiet", *ex["fit"]]) == 0
    broken = Path(shutil.copytree(root / "pica", root / "broken"))
    (broken / "pica.json").write_text("{not json")
    nockpt = Path(shutil.copytree(root / "pica", root / "nockpt"))
    for ckpt in (nockpt / "checkpoints").glob("*.pt"):
        ckpt.unlink()
    other = Path(shutil.copytree(capture, root / "other"))   # camera 400000 became 999999
    krt = (other / "KRT").read_text().split("\n")
    first = next(i for i, line in enumerate(krt) if line.strip())
    renamed, krt[first] = krt[first].strip(), "999999"
    (other / "KRT").write_text("\n".join(krt))
    for path in sorted(other.rglob(f"{renamed}*"), key=lambda q: -len(q.parts)):
        path.rename(path.with_name(path.name.replace(renamed, "999999", 1)))
    plain = root / "plain.txt"
    plain.write_text("plain\n")
    full = root / "full"
    full.mkdir()
    (full / "keep.txt").write_text("keep\n")
    empty = root / "empty"
    empty.mkdir()
    pose8 = root / "pose8.txt"
    pose8.write_text("1 0 0 0\n0 1 0 0\n")
    noface = root / "noface.mp4"
    _noise_video(noface)
    empty_video = root / "empty.mp4"
    empty_video.write_bytes(b"")
    person = sorted(p for p in corpus.iterdir() if p.is_dir())[0]
    pose_image = sorted((person / "images").rglob("*.png"))[0]
    from pica_mi.hfagp.spec import tiny_prior

    prior = tiny_prior(root / "prior")
    return World(root, capture, corpus, root / "pica", root / "pva", broken, nockpt, other,
                 plain, full, empty, root / "missing", pose8, pose_image,
                 pose_image.parent.name, noface, empty_video, prior)


def _noise_video(path: Path, frames: int = 6, size: int = 96) -> None:
    import imageio_ffmpeg
    import numpy as np

    rng = np.random.default_rng(0)
    gen = imageio_ffmpeg.write_frames(str(path), (size, size), fps=25, macro_block_size=1,
                                      ffmpeg_log_level="error")
    gen.send(None)
    for _ in range(frames):
        gen.send(rng.integers(0, 256, (size, size, 3), dtype=np.uint8))
    gen.close()


#: table entries that test one command of the README in two situations
README_COMMAND = {"render capture": "render", "render run": "render"}


def test_every_command_of_the_readme_is_in_the_table():
    """The README's command table, by command and subcommand (``fit pica``, ``render``),
    against the keys of :data:`COMMANDS`."""
    import re

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    table = readme[readme.index("## Commands"):readme.index("## Data formats")]
    listed = {m.group(1) + (f" {m.group(2)}" if m.group(2) else "") for m in
              re.finditer(r"^\| `pica-mi ([a-z]+)(?: ([a-z][a-z-]*))?\b", table, re.M)}
    covered = {README_COMMAND.get(c, c) for c in COMMANDS}
    assert {"synth", "info", "fit pica", "fit pva", "eval", "render", "render pva",
            "report pva", "assets import-ict", "assets lpips"} <= listed, listed
    assert listed <= covered, f"no bad-input cases for {sorted(listed - covered)}"
    assert len(CASES) >= 60


@pytest.mark.parametrize("command, label, argv, needle", CASES,
                         ids=[f"{c}: {label}" for c, label, _, _ in CASES])
def test_bad_input_is_one_line_and_nothing_changes(world, capsys, command, label, argv,
                                                   needle):
    from pica_mi.cli.main import main

    before = _snapshot(world.root)
    code = main([world.fill(a) for a in argv])
    out, err = capsys.readouterr()
    lines = [line for line in err.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("pica-mi: error:")]
    assert code == 2, (code, err)
    assert len(errors) == 1 and "Traceback" not in err, err
    assert world.fill(needle) in errors[0], errors[0]
    assert _snapshot(world.root) == before, "files changed"


def test_a_read_only_run_with_a_corrupt_newest_checkpoint_evaluates_with_the_older(
        world, tmp_path, monkeypatch, capsys):
    """The corrupt newest checkpoint cannot be renamed aside (a read-only folder: simulated,
    the suite runs as root); the older good one is used and the file stays."""
    import os

    from pica_mi.cli.main import main

    import torch

    run = Path(shutil.copytree(world.pica, tmp_path / "run"))
    newest = sorted((run / "checkpoints").glob("*.pt"))[-1]
    state = torch.load(newest, weights_only=True)
    state["step"] -= 1                                  # the older, good one
    torch.save(state, newest.with_name(f"step_{state['step']:08d}.pt"))
    newest.write_bytes(b"corrupt")
    real = os.replace

    def read_only(src, dst, *a, **k):
        if Path(src).parent == run / "checkpoints":
            raise PermissionError(13, "Permission denied", str(src))
        return real(src, dst, *a, **k)

    monkeypatch.setattr(os, "replace", read_only)
    out = tmp_path / "m.json"
    assert main(["eval", str(run), "--split", "train", "--out", str(out), "--lpips", "none",
                 "--quiet", "--max-images", "1"]) == 0, capsys.readouterr().err
    assert newest.read_bytes() == b"corrupt"
    assert json.loads(out.read_text())["train"]["n_images"] == 1


def test_a_checkpoint_of_another_model_is_one_line(world, tmp_path, capsys):
    """A well-formed checkpoint that does not fit the run's model (its configuration was
    edited): one line naming the checkpoint, not a traceback."""
    from pica_mi.cli.main import main

    run = Path(shutil.copytree(world.pica, tmp_path / "run"))
    info = json.loads((run / "pica.json").read_text())
    info["config"]["model"]["latent_channels"] = 3
    (run / "pica.json").write_text(json.dumps(info))
    assert main(["eval", str(run), "--split", "train", "--out", str(tmp_path / "m.json"),
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not fit this run's model" in err[0] and ".pt" in err[0]


def test_a_full_disk_is_one_line_and_keeps_what_was_written(world, tmp_path, monkeypatch,
                                                            capsys):
    """The disk fills up while ``eval`` writes its metrics: one line naming the file and the
    system's reason, and the metrics file of an earlier split stays as it was."""
    import errno
    import os

    from pica_mi.cli.main import main

    out = tmp_path / "metrics.json"
    assert main(["eval", str(world.pica), "--split", "train", "--out", str(out), "--lpips",
                 "none", "--quiet", "--max-images", "1"]) == 0
    kept = out.read_bytes()
    real = os.replace

    def full(src, dst, *a, **k):
        if Path(dst).parent == tmp_path:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(dst))
        return real(src, dst, *a, **k)

    monkeypatch.setattr(os, "replace", full)
    capsys.readouterr()
    assert main(["eval", str(world.pica), "--split", "heldout-cameras", "--out", str(out),
                 "--lpips", "none", "--quiet", "--max-images", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"pica-mi: error: {tmp_path}/metrics")
    assert "No space left on device" in err[0]
    assert out.read_bytes() == kept
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]   # no temporary left


def test_a_run_made_before_data_signatures_still_refuses_another_capture(world, tmp_path,
                                                                         capsys):
    """Runs written before run files recorded their data (no ``data`` key) are compared with
    the capture they name, when it is still there."""
    from pica_mi.cli.main import main

    run = Path(shutil.copytree(world.pica, tmp_path / "run"))
    info = json.loads((run / "pica.json").read_text())
    del info["data"]
    (run / "pica.json").write_text(json.dumps(info))
    assert main(["eval", str(run), "--split", "train", "--capture", str(world.other), "--out",
                 str(tmp_path / "m.json"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not the data the run was fitted to" in err[0]
    assert "999999" in err[0]
