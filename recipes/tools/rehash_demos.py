"""Write (or check) the ``manifest.json`` of demonstration sets: the SHA-256 and size of each file.

``save_demonstrations`` (and ``collect_demos.py``) write the manifest themselves, and loading a set
refuses any file that differs from it. A set made or edited by other means (metadata.json
fixed by hand, tensors written by another tool) needs a new manifest: this command first runs
every check loading makes but the manifest's (no symbolic links, meta.json keys inside the folder,
.memmap sizes, metadata.json field types and counts, finite observations and actions), so a set
that would be refused for another reason is not blessed, then writes ``manifest.json``.

Examples::

    python recipes/tools/rehash_demos.py runs/my_demos            # after editing the set on purpose
    python recipes/tools/rehash_demos.py --check torchrl_fmirl/data/demos/*   # verify, write nothing
    python recipes/tools/rehash_demos.py --shipped                # the package's own sets
"""
from __future__ import annotations

import argparse
import sys

from torchrl_fmirl.data.demonstrations import rehash_demonstrations
from torchrl_fmirl.data.manifest import verify_manifest
from torchrl_fmirl.data.store import SHIPPED_DIR, available_demonstrations


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sets", nargs="*", help="demonstration set folders (or shipped set names)")
    p.add_argument("--shipped", action="store_true", help=f"every set shipped in the package ({SHIPPED_DIR})")
    p.add_argument("--check", action="store_true",
                   help="only verify each set against its manifest (exit status 1 if one differs); write nothing")
    args = p.parse_args(argv)
    if args.shipped:
        args.sets = [*args.sets, *(str(SHIPPED_DIR / name) for name in available_demonstrations())]
    if not args.sets:
        p.error("name at least one set folder, or --shipped")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    failed = 0
    for name in args.sets:
        try:
            if args.check:
                path = verify_manifest(name)
                print(f"ok {path}")
                continue
            res = rehash_demonstrations(name)
        except ValueError as err:  # UnsafeFileError / ManifestMismatchError are ValueErrors, naming the file
            print(f"refused: {err}", file=sys.stderr)
            failed += 1
            continue
        changes = ", ".join(f"{kind} {', '.join(res[kind])}" for kind in ("added", "changed", "removed") if res[kind])
        print(f"wrote {res['path'] / 'manifest.json'} ({res['files']} files; "
              + ("new manifest" if res["new"] else changes or "unchanged") + ")")
    return 1 if failed else 0


def cli() -> None:
    """The ``fmirl-rehash-demos`` command (``python recipes/tools/rehash_demos.py`` from a checkout)."""
    sys.exit(main())


if __name__ == "__main__":
    cli()
