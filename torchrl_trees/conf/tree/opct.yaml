# Oblique predictive clustering trees (spyct's learner, reimplemented in torch).
name: opct
n_trees: 10               # T_max: candidates per iteration (they differ by their random init)
params: {}                # fitter hyperparameters, e.g. {C: 10, max_iter: 100, lr: 0.1, tol: 0.01}
