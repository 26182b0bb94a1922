"""The top-level names a user needs, each the object of the module that defines it."""

import importlib
import subprocess
import sys

import pytest

import torchrl_trees

WHERE = {
    "distill": "torchrl_trees.distillation",
    "evaluate": "torchrl_trees.rollout",
    "fit_cart": "torchrl_trees.fitting.cart",
    "fit_opct": "torchrl_trees.fitting.opct",
    "from_sb3": "torchrl_trees.oracles",
    "load_oracle": "torchrl_trees.oracles",
    "make_env": "torchrl_trees.envs",
    "ObliqueTree": "torchrl_trees.modules.tree",
    "TreePolicy": "torchrl_trees.modules.policy",
}


def test_all_lists_exactly_the_public_names():
    assert sorted(torchrl_trees.__all__) == sorted(WHERE)


@pytest.mark.parametrize("name", sorted(WHERE))
def test_each_public_name_is_the_defining_modules_object(name):
    defined = getattr(importlib.import_module(WHERE[name]), name)
    assert getattr(torchrl_trees, name) is defined
    assert name in dir(torchrl_trees)


def test_an_unknown_name_raises_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        torchrl_trees.nope  # noqa: B018


def test_importing_the_package_does_not_import_torchrl():
    code = "import sys, torchrl_trees; print('torchrl' in sys.modules, 'torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]
