"""Checkpoints written by earlier code still load and sample the same chunk.

``tests/data/{dp3,fgo}_tiny_d8b5528.pt`` were written by the code at d8b5528 (before the method
registry) from ``tests._policy_helpers.tiny_policy(name, seed=1)``; the ``.json`` beside each
holds the action it predicted then for ``tiny_obs(1, seed=2)`` with generator seed 3.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from fgo_studio.checkpoint import load_checkpoint
from tests._policy_helpers import tiny_obs

DATA = Path(__file__).parent / "data"


@pytest.mark.parametrize("name", ["dp3", "fgo"])
def test_a_checkpoint_of_the_pre_registry_code_loads_and_samples_the_same(name):
    ck = load_checkpoint(DATA / f"{name}_tiny_d8b5528.pt")
    assert ck.config.policy == name and ck.extra["step"] == 7
    assert type(ck.policy).__name__ == {"dp3": "DP3Policy", "fgo": "FGOPolicy"}[name]
    out = ck.policy.eval().predict_action(tiny_obs(1, seed=2), generator=torch.Generator().manual_seed(3)).action
    then = np.asarray(json.loads((DATA / f"{name}_tiny_d8b5528.json").read_text())["action"])
    np.testing.assert_allclose(out.numpy(), then, atol=1e-5)
