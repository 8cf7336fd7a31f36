"""Write a checkpoint's network weights without its optimiser and training state (what ships in
`weights/`; `Refiner.from_checkpoint` and `python -m rnnpose.train init_from=...` read it).

    python scripts/export_weights.py logs/run/checkpoints/best.ckpt weights/lmo.ckpt
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rnnpose.checkpoint import export_weights


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("output", type=Path)
    args = parser.parse_args()
    output = export_weights(args.checkpoint, args.output)
    print(f"wrote {output} ({output.stat().st_size / 2**20:.1f} MiB)")


if __name__ == "__main__":
    main()
