"""Combine network checkpoints trained with different seeds into one averaging checkpoint.

    python -m perception.ensemble out/train/multimodal.pt out/train/multimodal_s1.pt out/train/multimodal_s2.pt \
        --out checkpoints/multimodal.pt

The same as `python -m perception.train ... --ensemble K` when the members were trained in parallel (one process per
seed). The members must share model, configuration, reference point and input statistics (same dataset). Exit
status 2 with one line on stderr for a user error.
"""
from __future__ import annotations

import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    from rig.cli import Parser, description_of

    p = Parser(prog="python -m perception.ensemble", description=description_of(__doc__))
    p.add_argument("checkpoints", nargs="+", type=Path, help="the member checkpoints (networks of one model)")
    p.add_argument("--out", required=True, type=Path, help="the averaging checkpoint to write (required)")
    args = p.parse_args(argv)
    from perception.learning.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
    from perception.models.networks import NetworkModel

    try:
        models = [load_checkpoint(c) for c in args.checkpoints]
        for c, m in zip(args.checkpoints, models):
            if not isinstance(m, NetworkModel):
                raise CheckpointError(f"{c}: a {m.name!r} model; only networks can be averaged")
        model = NetworkModel.ensemble(models)
    except (CheckpointError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    info = dict(models[0].training, ensemble=len(models), members=[str(c) for c in args.checkpoints],
                member_training=[m.training for m in models])
    save_checkpoint(args.out, model, info)
    print(f"wrote {args.out}: {model.describe()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
