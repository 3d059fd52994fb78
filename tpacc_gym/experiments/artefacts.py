"""Shared plumbing of the scripts under results/: their command line and their meta.json."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from tpacc_gym.files import write_json_atomic
from tpacc_gym.provenance import git_commit, machine_info


def result_parser(doc: str, here: Path, **options) -> argparse.ArgumentParser:
    """--out (default: the script's folder), --plot-only, and `options`:
    name=(type, default, help) each, spelled --name-with-dashes on the command line."""
    parser = argparse.ArgumentParser(description=doc,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    for name, (kind, default, help_text) in options.items():
        parser.add_argument("--" + name.replace("_", "-"), dest=name, type=kind,
                            default=default, help=f"{help_text} (default {default})")
    parser.add_argument("--out", type=Path, default=here, help="output folder")
    parser.add_argument("--plot-only", action="store_true", help="redraw from existing data")
    return parser


def write_meta(parser: argparse.ArgumentParser, args: argparse.Namespace, script: str,
               t0: float, meta_file: str = "meta.json", **extra) -> None:
    """meta_file (default meta.json, in args.out): the command that reproduces the run
    (non-default options only), its runtime (s since t0), the commit and the machine."""
    skip = {"out", "plot_only", "help"}
    flags = "".join(f" --{a.dest.replace('_', '-')} {getattr(args, a.dest)}"
                    for a in parser._actions
                    if a.dest not in skip and getattr(args, a.dest) != a.default)
    meta = {"command": f"python {script}{flags}",
            "runtime_s": round(time.perf_counter() - t0, 1), **extra,
            "commit": git_commit(), "machine": machine_info()}
    write_json_atomic(args.out / meta_file, meta, indent=2)


def run_script(parser: argparse.ArgumentParser, argv, script: str, make, report,
               meta_file: str = "meta.json") -> int:
    """Parse, then (unless --plot-only) `make(args)` the data and write meta_file (`make` may
    return extra meta fields; another name where several scripts share a folder), then
    `report(args)` from the data files and print what it returns."""
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if not args.plot_only:
        write_meta(parser, args, script, t0, meta_file, **(make(args) or {}))
    print(report(args))
    return 0


def table_and_plot(table, plot):
    """A `report` for `run_script`: writes table(out) (Markdown) to out/table.md, draws
    plot(out) and returns the table."""
    def report(args: argparse.Namespace) -> str:
        text = table(args.out)
        (args.out / "table.md").write_text(text)
        plot(args.out)
        return text
    return report
