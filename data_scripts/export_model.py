#!/usr/bin/env python
"""Export a training checkpoint as the shipped model (no resume state, with a provenance record), or convert
an old (format-1, pickled) checkpoint to the safe format 2.

    python data_scripts/export_model.py RUN/last.pt ifmatch/assets/model_cpu.pt --command "ifmatch train ..."
    python data_scripts/export_model.py --convert OLD.pt NEW.pt --trust-pickle

Converting unpickles the old file (``torch.load(weights_only=False)``), which runs any code it holds: it
happens only with ``--trust-pickle``, for files whose origin you trust. The new file loads without that.
"""

import argparse
import json
import platform
import sys
from pathlib import Path

from ifmatch.checkpoint import convert_checkpoint, describe_checkpoint, export_checkpoint
from ifmatch.errors import IfmatchError
from ifmatch.train import read_log


def _provenance(checkpoint: Path, command: str, machine: str) -> dict:
    run = checkpoint.parent
    rows = read_log(run / "log.jsonl") if (run / "log.jsonl").exists() else []
    cpu = ""
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {
        "command": command,
        "machine": machine or f"{platform.node()} ({cpu})",
        "wall_seconds_logged": rows[-1]["seconds"] if rows else None,
        "note": "wall_seconds_logged counts from the start of the last (resumed) session of the run",
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", type=Path, nargs="?", help="RUN/last.pt")
    ap.add_argument("out", type=Path, nargs="?", help="e.g. ifmatch/assets/model_cpu.pt")
    ap.add_argument("--command", help="the training command, recorded verbatim (export)")
    ap.add_argument("--machine", default="", help="where it was trained (recorded verbatim)")
    ap.add_argument("--convert", nargs=2, type=Path, metavar=("OLD", "NEW"),
                    help="rewrite a format-1 checkpoint in format 2 (same weights, template and provenance)")
    ap.add_argument("--trust-pickle", action="store_true",
                    help="allow --convert to unpickle OLD (runs any code it holds: only for trusted files)")
    a = ap.parse_args(argv)
    try:
        if a.convert:
            if a.checkpoint or a.out or a.command:
                ap.error("--convert OLD NEW takes no other checkpoint, out or --command")
            out = convert_checkpoint(*a.convert, trust_pickle=a.trust_pickle)
        else:
            if not (a.checkpoint and a.out and a.command):
                ap.error("export needs CHECKPOINT OUT --command (or use --convert OLD NEW)")
            out = export_checkpoint(a.checkpoint, a.out, provenance=_provenance(a.checkpoint, a.command, a.machine))
        info = describe_checkpoint(out)
    except IfmatchError as exc:
        print(f"export_model: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    print(json.dumps(info, indent=2))
    print(f"{out}: {out.stat().st_size / 2**20:.1f} MiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
