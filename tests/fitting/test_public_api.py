"""The public surface of torchrl_trees.fitting: its names, and no private arguments or modules."""

import importlib
import inspect
import subprocess
import sys

import pytest

import torchrl_trees.fitting as fitting


def test_fitting_exports_exactly_its_public_names_from_public_modules():
    assert set(fitting.__all__) == {
        "LINEAR_DEFAULTS", "OPCT_DEFAULTS", "OPCTClassifier", "OPCTRegressor", "fit_cart", "fit_linear",
        "fit_linear_leaves", "fit_opct", "tree_seeds",
    }
    for name in fitting.__all__:
        module = getattr(getattr(fitting, name), "__module__", "torchrl_trees.fitting.opct")
        assert not any(part.startswith("_") for part in module.split(".")), (name, module)


def test_fit_opct_has_no_private_parameters():
    params = inspect.signature(fitting.fit_opct).parameters
    assert not [p for p in params if p.startswith("_")]


def test_each_lazy_name_is_the_defining_modules_object():
    for name in fitting.__all__:
        module = {"OPCTClassifier": "estimators", "OPCTRegressor": "estimators", "fit_cart": "cart",
                  "tree_seeds": "seeds", "LINEAR_DEFAULTS": "linear", "fit_linear": "linear",
                  "fit_linear_leaves": "linear"}.get(name, "opct")
        assert getattr(fitting, name) is getattr(importlib.import_module(f"torchrl_trees.fitting.{module}"), name)
        assert name in dir(fitting)
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        fitting.nope  # noqa: B018


def test_fitting_an_opct_imports_neither_scikit_learn_nor_torchrl():
    """Both cost seconds at start-up; a run that fits OPCTs needs neither until it asks for them."""
    code = (
        "import sys, torch\n"
        "from torchrl_trees.fitting import fit_opct\n"
        "x = torch.randn(64, 2); tree = fit_opct(x, (x[:, 0] > 0).long(), depth=2, seed=0)\n"
        "print(*(m in sys.modules for m in ('sklearn', 'tensordict', 'torchrl')))\n"
        "from torchrl_trees.fitting import OPCTClassifier\n"
        "print('sklearn' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False", "False", "True"]
