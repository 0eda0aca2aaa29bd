"""Learning: the WeightNet, the training losses (Eq. 8) and their chain rule (Eq. 9), the
NeuroMHE that learns online, the one trainer (episodes, convergence, checkpoints) whatever the
data source, and model files. Nothing here imports the simulator or the world's contexts."""

from cnmhe.learning._artifact import load_model, load_net, read_meta, save_model
from cnmhe.learning._checkpoint import latest_checkpoint
from cnmhe.learning._loss import (
    LOSS_KINDS,
    BlendLoss,
    Eq9,
    ForceLoss,
    LossConfig,
    LossKind,
    PaperLoss,
    SupervisedLoss,
    WindowLoss,
    blend_target,
    chain_rule,
)
from cnmhe.learning._nets import (
    ConstantNet,
    as_weightnet,
    build_net,
    constant_part,
    net_spec,
    skeleton_from_meta,
)
from cnmhe.learning._online import LearningNeuroMHE, LearnState
from cnmhe.learning._optim import ClippedAdam, cap_log_change
from cnmhe.learning._trainer import (
    CLOSED_LOOP_LR,
    PAPER_LR,
    STARTS,
    TrainConfig,
    TrainingSource,
    TrainResult,
    learner,
    model_meta,
    save_trained,
    train,
)
from cnmhe.learning._weightnet import WeightNet

__all__ = [
    "CLOSED_LOOP_LR", "LOSS_KINDS", "PAPER_LR", "STARTS", "BlendLoss", "ClippedAdam",
    "ConstantNet", "Eq9", "as_weightnet", "constant_part",
    "ForceLoss",
    "LearnState", "LearningNeuroMHE", "LossConfig", "LossKind", "PaperLoss", "SupervisedLoss",
    "TrainConfig", "TrainResult", "TrainingSource", "WeightNet", "WindowLoss", "blend_target",
    "build_net", "cap_log_change", "chain_rule",
    "latest_checkpoint", "learner", "load_model", "load_net",
    "model_meta", "net_spec", "read_meta", "save_model", "save_trained", "skeleton_from_meta",
    "train",
]
