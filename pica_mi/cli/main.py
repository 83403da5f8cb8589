"""``pica-mi``: the command line.

Every command exits 0 on success and 2 with a one-line ``pica-mi: error: ...`` on bad input
(missing or malformed files, unknown camera ids, bad options), without a traceback.
"""
from __future__ import annotations

import argparse
import sys

from pica_mi.cli import (assets_cmd, eval_cmd, fit_cmd, info_cmd, invert_cmd, prepare_cmd,
                         reenact_cmd, render_cmd, report_cmd, synth_cmd, track_cmd)

COMMANDS = {
    "synth": synth_cmd,
    "track": track_cmd,
    "info": info_cmd,
    "prepare": prepare_cmd,
    "fit": fit_cmd,
    "eval": eval_cmd,
    "render": render_cmd,
    "reenact": reenact_cmd,
    "invert": invert_cmd,
    "report": report_cmd,
    "assets": assets_cmd,
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pica-mi",
        description="Fit, render and evaluate neural face avatars on Mitsuba 3 and Dr.Jit.")
    parser.add_argument("--variant", default=None,
                        help="Mitsuba variant (default: $PICA_MI_VARIANT, else cuda_ad_rgb "
                             "when a GPU is present, else llvm_ad_rgb)")
    parser.add_argument("--allow-outside-paths", action="store_true",
                        help="let a capture's files (transforms.json's file_path, mask_path) "
                             "lie outside its folder; refused by default")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module in COMMANDS.items():
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from pica_mi.capture.errors import CaptureError
    from pica_mi.variant import LLVMVersionError

    from pica_mi.capture import Capture

    parser = build_parser()
    args = parser.parse_args(argv)
    Capture.allow_outside_paths = bool(args.allow_outside_paths)
    try:
        return int(args.run(args) or 0)
    except (CaptureError, LLVMVersionError, ValueError, KeyError, OSError) as exc:
        print(f"pica-mi: error: {error_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pica-mi: interrupted", file=sys.stderr)
        return 130
    finally:
        Capture.allow_outside_paths = False


def error_line(exc: BaseException) -> str:
    """The one line of a bad-input error: the file and the problem. An operating-system error
    (a full disk, a read-only folder, a file where a folder should be) names its file and the
    system's reason, not the errno."""
    if isinstance(exc, KeyError):
        return str(exc.args[0]) if exc.args else "missing key"
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        where = exc.filename if exc.filename2 is None else f"{exc.filename} -> {exc.filename2}"
        return f"{where}: {exc.strerror}"
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
