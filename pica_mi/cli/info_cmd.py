"""``pica-mi info DIR``: what a capture (or corpus) holds and what is missing."""
from __future__ import annotations

import json


def add_parser(sub) -> None:
    p = sub.add_parser("info", help="describe a capture or corpus", description=__doc__)
    p.add_argument("path", help="capture folder (Multiface layout or transforms.json) or corpus")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.add_argument("--check", action="store_true",
                   help="also decode every file and report problems (slower)")
    p.set_defaults(run=run)


def run(args) -> int:
    from pathlib import Path

    from pica_mi.capture import Capture

    root = Path(args.path)
    corpus = root / "corpus.json"
    if corpus.exists():
        names = _corpus_identities(corpus)
        infos = {n: _describe(Capture.open(root / n), args.check) for n in names}
        if args.json:
            print(json.dumps(infos, indent=1))
        else:
            print(f"corpus {root}: {len(names)} identities")
            for n, info in infos.items():
                print(f"\n[{n}]")
                _print_text(info)
        return 1 if any(i["problems"] for i in infos.values()) else 0
    info = _describe(Capture.open(root), args.check)
    if args.json:
        print(json.dumps(info, indent=1))
    else:
        _print_text(info)
    return 1 if info["problems"] else 0


def _corpus_identities(path) -> list[str]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    names = data.get("identities") if isinstance(data, dict) else None
    if (not isinstance(names, list) or not names
            or not all(isinstance(n, str) and n and "/" not in n for n in names)):
        raise ValueError(f"{path}: expected an object with a non-empty 'identities' list of "
                         f"folder names")
    return names


def _describe(capture, check: bool) -> dict:
    from pica_mi.capture.prepare import needs_preparing

    info = capture.summary()
    info["problems"] = capture.validate(check_images=check)
    info["lacks"] = needs_preparing(capture)
    return info


def _print_text(info: dict) -> None:
    print(f"capture   {info['root']} ({info['format']})")
    print(f"cameras   {info['num_cameras']}: {', '.join(info['camera_ids'][:8])}"
          f"{' ...' if info['num_cameras'] > 8 else ''}")
    print(f"resolution {', '.join(f'{k} ({v} cams)' for k, v in info['resolutions'].items())}")
    print(f"segments  {len(info['segments'])}, frames {info['num_frames']}")
    for seg, n in info["segments"].items():
        print(f"  {seg}: {n} frames")
    for key in ("images", "masks", "backgrounds", "tracked_meshes", "head_poses", "textures"):
        c = info[key]
        print(f"{key:15s} {c['present']} present, {c['missing']} missing")
    if "frame_list" in info:  # what only the Multiface layout has
        print(f"frame list {'yes' if info['frame_list'] else 'no'}, per-camera textures "
              f"{info['view_textures']['present']}, statistics "
              f"{', '.join(info['statistics']) or 'none'}, audio "
              f"{len(info['audio'])} of {len(info['segments'])} segments")
    print(f"manifest  {'yes' if info['manifest'] else 'no'}")
    for line in info.get("lacks", []):
        print(f"lacks     {line}")
    if info["problems"]:
        print(f"problems  {len(info['problems'])}:")
        for p in info["problems"][:20]:
            print(f"  - {p}")
    else:
        print("problems  none")
