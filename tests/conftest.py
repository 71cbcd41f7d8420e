import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
# Keep test builds inside the work tree unless the caller chose a cache.
os.environ.setdefault("INVCTL_CACHE_DIR", str(ROOT / ".invctl_cache"))

import pytest  # noqa: E402

from codegen.design.config import load_preset  # noqa: E402


def pytest_addoption(parser):
    parser.addoption("--update-golden", action="store_true",
                     help="rewrite tests/golden/ from what the generators emit now (review the diff, then commit)")


# Tiers (README "Tests"): a test that takes one of these fixtures runs a design (marker "design"), one that
# takes the HIL fixtures or is marked by hand boots vcan/UML (marker "hil"); the rest are unit tests.
DESIGN_FIXTURES = {"design_result", "problem", "design_dir", "short_problem", "short", "robust_short", "strained",
                   "robust_dir", "generated", "verified", "both_numerics", "limited", "ctrl", "iface"}
HIL_FIXTURES = {"hil", "nominal", "perturbed"}


# Parallel runs (`make test`: pytest-xdist, `-n auto --dist loadgroup`): each module is one group, so its
# module fixtures are built once, on one worker; modules that share a session fixture name one group
# (`pytestmark = pytest.mark.xdist_group(...)`). The workers take groups in collection order
# (`--no-loadscope-reorder`), so the longest modules (measured with --durations) go first and the short
# ones fill the tail; the second needs no arm model, so its worker does not wait on the first's derivation.
LONGEST_FIRST = ("test_joint_servo", "test_hil_vcan", "test_target_m4", "test_hil_flexarm", "test_design", "test_gen_robust",
                 "test_hil_robust", "test_gen_controller", "test_fixture_designs", "test_robust_design",
                 "test_hil_fuzz", "test_frontier_bookkeeping", "test_modes_2x2", "test_sweep", "test_golden_ctrl",
                 "test_gen_specialize")


def pytest_collection_modifyitems(config, items):
    for item in items:
        names = set(item.fixturenames)
        if names & DESIGN_FIXTURES:
            item.add_marker(pytest.mark.design)
        if names & HIL_FIXTURES:
            item.add_marker(pytest.mark.hil)
        if item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda it: rank.get(it.module.__name__.rsplit(".", 1)[-1], len(rank)))


@pytest.fixture(scope="session")
def update_golden(request) -> bool:
    return bool(request.config.getoption("--update-golden"))


@pytest.fixture(scope="session")
def preset():
    """The preset with the paper's exact law (control.structure = "exact") on the paper's quintic
    (harmonics.base = "quintic", base_degree = 5): the issue-2..7 figures and
    the exact controller's C, HIL and fuzz tests run on it; the default (robust) structure has its own
    tests (test_joint_servo, test_gen_robust, test_hil_robust)."""
    from dataclasses import replace
    cfg = load_preset("neusser2022")
    # the paper's law on the paper's w_A: the plain quintic (the preset's robust structure uses a shaped septic)
    return replace(cfg, control=replace(cfg.control, structure="exact"),
                   harmonics=replace(cfg.harmonics, base="quintic", base_degree=5))


@pytest.fixture(scope="session")
def model():
    from codegen.model.arm import ArmModel
    return ArmModel.get(3, 3)


@pytest.fixture(scope="session")
def arm(preset):
    return preset.arm_params()


@pytest.fixture(scope="session")
def design_result(preset):
    from codegen.design.pipeline import design
    return design(preset)


@pytest.fixture(scope="session")
def problem(preset):
    from codegen.design.problem import prepare
    return prepare(preset)
