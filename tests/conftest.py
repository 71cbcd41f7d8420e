import math

import numpy as np
import pytest

from codegen.config import load_preset


@pytest.fixture(scope="session")
def preset():
    return load_preset("neusser2022")


@pytest.fixture(scope="session")
def model():
    from codegen.model import ArmModel
    return ArmModel.get(3, 3)


@pytest.fixture(scope="session")
def arm(preset):
    return preset.arm_params()


@pytest.fixture(scope="session")
def design_result(preset):
    from codegen.design import design
    return design(preset)


@pytest.fixture(scope="session")
def problem(preset):
    from codegen.design import prepare
    return prepare(preset)
