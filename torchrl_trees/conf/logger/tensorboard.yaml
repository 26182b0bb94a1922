# TensorBoard events in <run dir>/tensorboard (view: tensorboard --logdir outputs)
backend: tensorboard
