"""Learning: the WeightNet, the training losses (Eq. 8) and chain rule (Eq. 9), online training
inside the closed loop, model files."""

from cnmhe.learning._artifact import load_model, load_net, read_meta, save_model
from cnmhe.learning._loss import blend_target, loss_and_grad, window_loss
from cnmhe.learning._losses import LOSS_KINDS, LossConfig
from cnmhe.learning._nets import ConstantNet, build_net, net_spec
from cnmhe.learning._online import LearningNeuroMHE
from cnmhe.learning._train import (
    EVAL_SEED_BASE,
    TrainConfig,
    TrainResult,
    save_trained,
    train_context,
    train_contexts,
)
from cnmhe.learning._weightnet import WeightNet

__all__ = [
    "EVAL_SEED_BASE", "LOSS_KINDS", "ConstantNet", "LearningNeuroMHE", "LossConfig",
    "TrainConfig", "TrainResult", "WeightNet", "blend_target", "build_net", "load_model",
    "load_net", "loss_and_grad", "net_spec", "read_meta", "save_model", "save_trained",
    "train_context", "train_contexts", "window_loss",
]
