"""Every config file in experiments/ loads through the CLI's own parsing into a valid population."""

from pathlib import Path

import pytest

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
CONFIG_FILES = sorted(p.name for p in EXPERIMENTS.glob("*.py") if "\nconfig = " in p.read_text())


def test_the_config_files_are_found():
    assert {"swimmer_best.py", "pbt_swimmer.py", "pbt_mountain_car.py"} <= set(CONFIG_FILES)


@pytest.mark.parametrize("file", CONFIG_FILES)
def test_config_file_loads_and_its_pbt_block_is_valid(file):
    from ddpg_jax import config_file, pbt

    spec = config_file.load_config_file(str(EXPERIMENTS / file))
    population = spec.population()
    assert population.size >= spec.seeds >= 1
    if spec.pbt is not None:
        pbt.validate(spec.pbt, spec.config)  # raises ConfigError on a block that could not run
        assert population.size >= 4, "PBT needs members to replace"
