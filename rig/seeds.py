"""The seed registry: every block of drop seeds the project uses, what it is for, and none overlapping.

A drop is a function of its scenario and seed, so a seed used to make training data must never reappear in a demo, a
regression or an evaluation: a replayed training drop measures memory, not prediction. Every dataset, development
set, lockbox, demo and CI run draws its seeds from its own block here (`block(name)`); `check_disjoint()` (run by
the tests) proves that no two blocks share a seed. Blocks are global (the same seed in two scenarios still counts
once), half-open `[start, stop)`, and generous: a dataset simulates about 1.6 seeds per accepted drop.

    from rig.seeds import block
    seeds = block("demo").seeds(20)          # range(1_000_000, 1_000_020)

`docs/seeds.md` is the table of this registry, with which set chose what; `python -m rig.seeds` prints it.
"""
from __future__ import annotations

from dataclasses import dataclass


class SeedRegistryError(ValueError):
    """An unknown block name, a block too small for a request, or two blocks that overlap."""


@dataclass(frozen=True)
class SeedBlock:
    """Seeds `start` .. `stop - 1`, reserved for one use.

    Attributes:
        name: the registry key. start, stop: the half-open range. kind: dataset, development, evaluation, lockbox,
        demo, ci or tests. use: what the block is for, and how far it is used.
    """

    name: str
    start: int
    stop: int
    kind: str
    use: str

    def __post_init__(self) -> None:
        if not (0 <= self.start < self.stop):
            raise SeedRegistryError(f"seed block {self.name!r}: start {self.start} must be >= 0 and below stop "
                                    f"{self.stop}")
        if self.kind not in KINDS:
            raise SeedRegistryError(f"seed block {self.name!r}: kind {self.kind!r}; valid kinds: {', '.join(KINDS)}")

    def __contains__(self, seed: int) -> bool:
        return self.start <= seed < self.stop

    def seeds(self, n: int, offset: int = 0) -> range:
        """The block's seeds `offset` .. `offset + n - 1` (counted from its start).

        Raises:
            SeedRegistryError: the request does not fit inside the block.
        """
        first = self.start + int(offset)
        if n < 0 or offset < 0 or first + n > self.stop:
            raise SeedRegistryError(f"{n} seeds from offset {offset} do not fit in block {self.name!r} "
                                    f"({self.start}-{self.stop - 1})")
        return range(first, first + int(n))


KINDS = ("dataset", "development", "evaluation", "lockbox", "demo", "ci", "tests")

SEED_BLOCKS: tuple[SeedBlock, ...] = (
    SeedBlock("S", 0, 50_000, "dataset", "datasets S (cube_30cm_ideal) and SR (cube_30cm, realistic sensors): "
              "train / val / test of the ideal-sensor and the default models; 2284 and 2243 seeds simulated for "
              "1404 drops each"),
    SeedBlock("tests", 70_000, 80_000, "tests", "the test suite's tiny generated datasets (conftest: from 70000)"),
    SeedBlock("H", 100_000, 200_000, "dataset", "datasets H (cube_35cm_ideal), the paper's fine-tuning set, and HR "
              "(cube_35cm, realistic sensors)"),
    SeedBlock("T", 200_000, 300_000, "dataset", "datasets T (prism_30cm_ideal), the paper's fine-tuning set, and TR "
              "(prism_30cm, realistic sensors)"),
    SeedBlock("HL", 300_000, 400_000, "evaluation", "HL: 800 cube_35cm drops scoring fine-tuning on H"),
    SeedBlock("recovery_dev", 500_000, 600_000, "development",
              "closed-loop development of the recovery (500000-500099: the top-down-only runs)"),
    SeedBlock("recovery_accept", 620_000, 630_000, "evaluation",
              "closed-loop acceptance, 620000-620099, rerun after every recovery change (so development too)"),
    SeedBlock("recovery_fresh", 630_000, 640_000, "evaluation", "closed-loop check of the v4 model, 630000-630099"),
    SeedBlock("U", 900_000, 950_000, "evaluation",
              "U: 150 cube_30cm drops, generated before any model; scored for every model version, so looked at "
              "before v4 was chosen"),
    SeedBlock("V", 950_000, 980_000, "development", "V: 400 cube_30cm drops on which the v4 model was chosen"),
    SeedBlock("W", 980_000, 1_000_000, "evaluation", "W: 400 cube_30cm drops, looked at only after v4 was chosen"),
    SeedBlock("demo", 1_000_000, 1_010_000, "demo", "python -m demo.run's default trials and the docs' examples"),
    SeedBlock("ci", 1_010_000, 1_020_000, "ci", "the closed-loop success-rate regressions and episode tests"),
    SeedBlock("development", 1_100_000, 1_200_000, "development",
              "new development sets (robustness, sensor realism): choices are made here"),
    SeedBlock("lockbox_cube_30cm", 2_000_000, 2_100_000, "lockbox",
              "cube_30cm lockbox under realistic sensors: generated once, scored once, at the end"),
    SeedBlock("lockbox_cube_35cm", 2_100_000, 2_200_000, "lockbox", "cube_35cm lockbox, as above"),
    SeedBlock("lockbox_prism_30cm", 2_200_000, 2_300_000, "lockbox", "prism_30cm lockbox, as above"),
    SeedBlock("lockbox2_cube_30cm", 2_300_000, 2_400_000, "lockbox",
              "second cube_30cm lockbox, for models trained after the first lockboxes were scored (2026-12-21)"),
    SeedBlock("lockbox3_cube_30cm", 2_400_000, 2_500_000, "lockbox",
              "third cube_30cm lockbox, for the baselines retrained after the second was scored (2026-12-22)"),
)
"""Every reserved block, in seed order."""

_BY_NAME = {b.name: b for b in SEED_BLOCKS}


def block(name: str) -> SeedBlock:
    """The block called `name`.

    Raises:
        SeedRegistryError: no such block (the message lists them).
    """
    try:
        return _BY_NAME[name]
    except KeyError:
        raise SeedRegistryError(f"no seed block {name!r}; blocks: {', '.join(_BY_NAME)}") from None


DATASETS_SHARING_A_BLOCK = {"SR": "S", "HR": "H", "TR": "T"}
"""Datasets made from another dataset's block: SR, HR and TR are S's, H's and T's seeds under the realistic sensors
(the same release disturbances, other rooms, noise, cameras and fingers), so they add no seed to any block."""


def dataset_block(name: str) -> SeedBlock:
    """The block the dataset called `name` draws its seeds from: its own, or the one it shares.

    Raises:
        SeedRegistryError: no such block (the message lists them).
    """
    return block(DATASETS_SHARING_A_BLOCK.get(name, name))


def blocks_of(seed: int) -> list[SeedBlock]:
    """The blocks that contain `seed` (at most one while the registry is disjoint)."""
    return [b for b in SEED_BLOCKS if seed in b]


def check_disjoint(blocks=SEED_BLOCKS) -> None:
    """Raises SeedRegistryError naming the first two blocks that share a seed, or two blocks of one name."""
    names = [b.name for b in blocks]
    if len(set(names)) != len(names):
        raise SeedRegistryError(f"seed block names repeat: {sorted(n for n in set(names) if names.count(n) > 1)}")
    ordered = sorted(blocks, key=lambda b: b.start)
    for a, b in zip(ordered, ordered[1:]):
        if b.start < a.stop:
            raise SeedRegistryError(f"seed blocks {a.name!r} ({a.start}-{a.stop - 1}) and {b.name!r} "
                                    f"({b.start}-{b.stop - 1}) overlap")


def markdown_table(blocks=SEED_BLOCKS) -> str:
    """The registry as a Markdown table (docs/seeds.md holds it)."""
    rows = ["| block | seeds | kind | use |", "| --- | --- | --- | --- |"]
    rows += [f"| {b.name} | {b.start}-{b.stop - 1} | {b.kind} | {b.use} |" for b in blocks]
    return "\n".join(rows) + "\n"


def main(argv=None) -> int:
    """`python -m rig.seeds`: print the registry as a Markdown table."""
    from rig.cli import Parser, description_of

    Parser(prog="python -m rig.seeds", description=description_of(main.__doc__)).parse_args(argv)
    check_disjoint()
    print(markdown_table(), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
