#!/usr/bin/env python
"""Export a training checkpoint as the shipped model (no optimizer state, with a provenance record)."""

import argparse
import json
import platform
from pathlib import Path

from ifmatch.train import describe_checkpoint, export_checkpoint, read_log


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("checkpoint", type=Path, help="RUN/last.pt")
    ap.add_argument("out", type=Path, help="e.g. ifmatch/assets/model_cpu.pt")
    ap.add_argument("--command", required=True, help="the training command, recorded verbatim")
    ap.add_argument("--machine", default="", help="where it was trained (recorded verbatim)")
    a = ap.parse_args()
    run = a.checkpoint.parent
    rows = read_log(run / "log.jsonl") if (run / "log.jsonl").exists() else []
    cpu = ""
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    prov = {
        "command": a.command,
        "machine": a.machine or f"{platform.node()} ({cpu})",
        "wall_seconds_logged": rows[-1]["seconds"] if rows else None,
        "note": "wall_seconds_logged counts from the start of the last (resumed) session of the run",
    }
    export_checkpoint(a.checkpoint, a.out, provenance=prov)
    info = describe_checkpoint(a.out)
    print(json.dumps(info, indent=2))
    print(f"{a.out}: {a.out.stat().st_size / 2**20:.1f} MiB")


if __name__ == "__main__":
    main()
