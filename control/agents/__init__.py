"""The learner: networks per architecture, HER episode replay, normaliser, DDPG, the training
loop. Imports nothing from control.envs or control.sim: it trains any gymnasium goal env."""

from control.agents.architectures import ARCHITECTURES, ArchSpec
from control.agents.config import AgentConfig, AgentConfigError, DDPGConfig, HERConfig, ObservationLayout, PrivilegedLayout
from control.agents.ddpg import DDPGAgent, NonFiniteLossError
from control.agents.replay import Batch, Episode, EpisodeReplay, Normalizer
from control.agents.train import LoopConfig, Trainer, load_checkpoint

__all__ = ["ARCHITECTURES", "AgentConfig", "AgentConfigError", "ArchSpec", "Batch", "DDPGAgent", "DDPGConfig",
           "Episode", "EpisodeReplay", "HERConfig", "LoopConfig", "NonFiniteLossError", "Normalizer",
           "ObservationLayout", "PrivilegedLayout", "Trainer", "load_checkpoint"]
