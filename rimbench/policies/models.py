"""Compatibility re-exports: the learned models' pieces moved to config, layers, losses,
inference, checkpoint and registry (all under rimbench.policies). New code imports from those."""

from rimbench.policies.checkpoint import (count_parameters, load_checkpoint, load_state_strict,
                                          read_checkpoint_meta, save_checkpoint)
from rimbench.policies.config import (CONFIGS, DETECTOR_SOURCES, OPTIONAL_STEP_KEYS, STEP_KEYS,
                                      ModelConfig, get_config)
from rimbench.policies.inference import POSE_ACTIONS, CollisionMask, masked_argmax
from rimbench.policies.layers import (GoalDetector, ObservationEncoder, PolicyNet,
                                      PositionalEncoder, PositionalEncoderLayer, detach_state,
                                      sinusoidal_embedding)
from rimbench.policies.losses import (action_accuracy, action_loss, combine_losses,
                                      count_inflections, episode_weighted_mean,
                                      explicit_map_loss, inflection_coefficient,
                                      inflection_weights, semantic_loss, visual_prediction_loss)
from rimbench.policies.registry import make_model, model_class, register_model
from rimbench.policies.registry import model_kinds as _kind_names
from rimbench.tasks.actions import Action

STOP = int(Action.STOP)


def model_kinds() -> dict[str, type]:
    """{kind: model class} (rimbench.policies.registry.model_kinds lists the names only)."""
    return {kind: model_class(kind) for kind in _kind_names()}
