"""The public surface of torchrl_trees.fitting: its names, and no private arguments or modules."""

import inspect

import torchrl_trees.fitting as fitting


def test_fitting_exports_exactly_its_public_names_from_public_modules():
    assert set(fitting.__all__) == {
        "OPCT_DEFAULTS", "OPCTClassifier", "OPCTRegressor", "fit_cart", "fit_opct", "tree_seeds",
    }
    for name in fitting.__all__:
        module = getattr(getattr(fitting, name), "__module__", "torchrl_trees.fitting.opct")
        assert not any(part.startswith("_") for part in module.split(".")), (name, module)


def test_fit_opct_has_no_private_parameters():
    params = inspect.signature(fitting.fit_opct).parameters
    assert not [p for p in params if p.startswith("_")]
