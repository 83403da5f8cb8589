"""``pica-mi assets``: import external head models into pica-mi's own formats."""
from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("assets", help="import head models", description=__doc__)
    asub = p.add_subparsers(dest="asset_command", required=True, metavar="ASSET_COMMAND")
    ict = asub.add_parser("import-ict", help="import an ICT-FaceKit folder of OBJ files (or its "
                          "compact npz) into a pica-mi head-model npz")
    ict.add_argument("path", help="ICT-FaceKit FaceXModel folder, or ict_facekit.npz")
    ict.add_argument("--out", required=True, help="output .npz")
    ict.add_argument("--coarse", type=int, default=0,
                     help="also write <out>_coarse.npz, a tracking mesh of about N vertices")
    ict.set_defaults(run=run_import_ict)


def run_import_ict(args) -> int:
    from pathlib import Path

    from pica_mi.head import coarse_mesh, import_ict_folder, load_ict_npz

    src = Path(args.path)
    if not src.exists():
        raise FileNotFoundError(f"{src}: no such file or folder")
    if src.is_file() and src.suffix == ".npz":
        head = load_ict_npz(src)
    else:
        head = import_ict_folder(src)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    head.save_npz(out)
    print(f"wrote {out}: {len(head.vertices)} vertices, {len(head.faces)} faces, "
          f"{len(head.expression_names)} expressions, {len(head.identity_names)} identity modes")
    if args.coarse:
        coarse, _ = coarse_mesh(head, target_vertices=args.coarse)
        cpath = out.with_name(out.stem + "_coarse.npz")
        coarse.save_npz(cpath)
        print(f"wrote {cpath}: {len(coarse.vertices)} vertices")
    return 0
