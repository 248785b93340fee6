"""The seed registry: no two blocks share a seed, and every seeded run the project documents or tests draws from the
block meant for it (so no demo, regression or evaluation replays a training drop)."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from rig.seeds import (SEED_BLOCKS, SeedBlock, SeedRegistryError, block, blocks_of, check_disjoint, dataset_block,
                       markdown_table)

ROOT = Path(__file__).resolve().parents[1]


def test_no_two_blocks_overlap_and_overlaps_are_caught():
    check_disjoint()
    assert all(len(blocks_of(b.start)) == 1 and len(blocks_of(b.stop - 1)) == 1 for b in SEED_BLOCKS)
    with pytest.raises(SeedRegistryError, match="'a' .* and 'b' .* overlap"):
        check_disjoint([SeedBlock("a", 0, 100, "dataset", ""), SeedBlock("b", 99, 200, "demo", "")])
    with pytest.raises(SeedRegistryError, match="repeat"):
        check_disjoint([SeedBlock("a", 0, 10, "dataset", ""), SeedBlock("a", 10, 20, "demo", "")])


def test_unknown_names_and_requests_beyond_a_block_are_refused():
    with pytest.raises(SeedRegistryError, match="no seed block 'nope'; blocks: S, tests, H"):
        block("nope")
    demo = block("demo")
    assert demo.seeds(3) == range(demo.start, demo.start + 3)
    with pytest.raises(SeedRegistryError, match="do not fit"):
        demo.seeds(demo.stop - demo.start + 1)
    with pytest.raises(SeedRegistryError, match="kind"):
        SeedBlock("x", 0, 1, "nope", "")


def test_the_demo_and_the_regressions_use_blocks_no_dataset_uses():
    from demo.run import DEFAULT_SEED, DEFAULT_TRIALS
    from tests import test_recovery_episodes as episodes
    from tests.conftest import TINY_COUNT, TINY_SEED

    for first, n, name in ((DEFAULT_SEED, DEFAULT_TRIALS, "demo"), (episodes.CI[0], len(episodes.CI), "ci"),
                           (TINY_SEED, 3 * TINY_COUNT, "tests")):
        assert [b.name for b in blocks_of(first)] == [name] and [b.name for b in blocks_of(first + n - 1)] == [name]
    assert block("demo").kind == "demo" and block("ci").kind == "ci"


def test_every_documented_dataset_command_seeds_from_its_own_block():
    text = (ROOT / "docs" / "datasets.md").read_text()
    commands = re.findall(r"generate .*--seed (\d+)\s+--out data/(\w+)", text)
    assert {name for _, name in commands} >= {"S", "SR", "H", "T", "U", "V", "W", "HL"}
    for seed, name in commands:
        assert int(seed) == dataset_block(name).start, f"data/{name}: --seed {seed}"


def test_docs_hold_the_registry_table():
    assert markdown_table() in (ROOT / "docs" / "seeds.md").read_text()
