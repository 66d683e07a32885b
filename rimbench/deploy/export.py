"""`rimbench export --policy rim --format torchscript --out rim.pt`: one step of a learned
policy as a TorchScript archive that runs with torch alone (no rimbench import).

The archive's `forward` is the frozen RGB-D encoder (its resize and normalisation included)
and one model step, with the recurrent memory as an explicit input and output:

    logits, memory, goal, goal_area = net(rgb, depth, gps, compass, objectgoal, prev_action, step, memory)
    rgb (1, H, W, 3) uint8 | depth (1, H, W, 1) float32 m | gps (1, 2) float32 | compass (1, 1)
    float32 | objectgoal, prev_action, step (1,) int64 | memory as `net.initial_memory`
    -> logits (1, 6) float32 over the action ids, the next memory, goal (1,) float32, the
    model's goal detector's P(goal in view), and goal_area (1,) float32, its goal's pixel
    fraction (both 1 for a model without a detector)

An episode starts from `net.initial_memory`, prev_action = `none_action` and step = 0; the
archive's extra file `rimbench.json` holds these, the contract (rimbench.deploy.contract),
the inference rules the checkpoint runs with (sampled moves, the stop gate on `goal`, the
area rule on `goal_area`, the stop threshold) and where the weights came from. What the
policy does around the outputs (those rules, the collision mask after a blocked move, the
lidar guard) is the robot's, in a few lines of numpy: docs/robot-interface.md has the reference implementation, which the
tests run against rimbench's own policy.

A goal-cells model's archive also holds its cell head and computes the cells from the same
two inputs (rimbench.policies.cells); a visit-map model's needs a pose history the inputs
do not carry, and is refused.

The traced graph is fixed to the benchmark camera's H x W and batch 1. The episodic model's
memory grows by one token a step, which a trace cannot follow: it is not exported. ONNX would
need onnxruntime, which rimbench does not depend on.
"""

from __future__ import annotations

import io
import json
import warnings
from pathlib import Path

import torch
from torch import nn

from rimbench.deploy.contract import Contract
from rimbench.errors import RimbenchError
from rimbench.io import atomic_write_bytes
from rimbench.policies.base import PolicyContext, make_policy
from rimbench.policies.cells import depth_cells_torch, encoder_maps, quantized
from rimbench.tasks.benchmark import get_benchmark

FORMATS = ("torchscript",)
EXPORTABLE = ("rim", "gru")
EXTRA_FILE = "rimbench.json"
EXPORT_VERSION = "rimbench-export-4"   # 2: goal, inference rules; 3: sample_stop, no_reversal; 4: goal_area, stop_area


class PolicyStep(nn.Module):
    """Encoder + one model step with explicit memory (what the archive traces); for a
    goal-cells model the cell head on the encoder's maps and the per-cell depth of the frame
    too, quantised as the policy reads them (rimbench.policies.cells)."""

    def __init__(self, encoder, model, initial_memory: torch.Tensor, cell_head: nn.Module | None = None,
                 far: float = 0.0):
        super().__init__()
        self.encoder_modules = nn.ModuleList(encoder.modules())   # registered: traced as weights
        self._encoder = encoder
        self.model = model
        self.cell_head, self.far = cell_head, float(far)
        self.register_buffer("initial_memory", initial_memory.clone())

    def forward(self, rgb, depth, gps, compass, objectgoal, prev_action, step, memory):
        if self.cell_head is None:
            rgb_f, depth_f = self._encoder._encode_batch(rgb, depth[..., 0])
        else:
            rgb_f, depth_f, maps = encoder_maps(self._encoder, rgb, depth[..., 0], self.cell_head.levels)
        obs = {"rgb": rgb_f.float(), "depth": depth_f.float(), "gps": gps, "compass": compass,
               "objectgoal": objectgoal, "prev_action": prev_action, "step": step}
        if self.cell_head is not None:
            obs["cells"] = quantized(torch.sigmoid(self.cell_head(maps)))
            obs["cell_depth"] = quantized(depth_cells_torch(depth[..., 0], self.far))
        logits, memory = self.model.step(obs, memory)
        if self.model.encoder.detector is None:
            return logits, memory, torch.ones(1), torch.ones(1)
        scores = self.model.encoder.goal_scores(obs, objectgoal)   # [P, sqrt(area)], as the policy's
        return logits, memory, scores[:, 0], scores[:, 1] ** 2


def example_inputs(contract: Contract, memory: torch.Tensor) -> tuple:
    h, w = contract.camera.height, contract.camera.width
    gen = torch.Generator().manual_seed(0)
    depth = torch.rand(1, h, w, 1, generator=gen) * 4.5 + 0.5
    return (torch.randint(0, 256, (1, h, w, 3), dtype=torch.uint8, generator=gen), depth,
            torch.zeros(1, 2), torch.zeros(1, 1), torch.zeros(1, dtype=torch.long),
            torch.full((1,), 6, dtype=torch.long), torch.zeros(1, dtype=torch.long), memory)


def export_policy(policy_name: str, out, benchmark: str = "objectnav-tiago",
                  checkpoint: str | None = None, fmt: str = "torchscript") -> dict:
    """Write the archive atomically to `out`; returns its rimbench.json metadata."""
    if fmt not in FORMATS:
        raise RimbenchError(f"--format {fmt}: expected one of {', '.join(FORMATS)} (ONNX needs "
                            f"onnxruntime, which rimbench does not depend on)")
    if policy_name not in EXPORTABLE:
        raise RimbenchError(f"--policy {policy_name}: exportable are {', '.join(EXPORTABLE)} (the "
                            f"episodic model's memory grows each step; fbe/random are not networks)")
    bench = get_benchmark(benchmark)
    context = PolicyContext.from_benchmark(bench)
    kwargs = {"checkpoint": checkpoint} if checkpoint else {}
    policy = make_policy(policy_name, context, **kwargs)
    if policy.ground_truth_goal or policy.ground_truth_cells:
        raise RimbenchError(f"checkpoint {policy.checkpoint} reads the simulator's ground-truth "
                            f"goal detector: a robot cannot feed it")
    if policy.stop_near > 0:
        raise RimbenchError(f"checkpoint {policy.checkpoint} runs with stop_near={policy.stop_near:g}, "
                            f"which the archive's outputs do not carry yet: serve it with `rimbench serve` instead")
    if policy.model.config.visit_map:
        raise RimbenchError(f"checkpoint {policy.checkpoint} reads a visit map, which the "
                            f"archive's inputs do not carry yet: serve it with `rimbench serve` instead")
    lidar = bench.embodiment.lidar
    contract = Contract.from_context(context, policy_name, policy.needs,
                                     lidar.max_range if lidar else None)
    model = policy.model.eval()
    memory = model.initial_state(1).detach().clone()
    cells = policy.cell_detector
    step = PolicyStep(policy.encoder, model, memory, cells.head if cells is not None else None,
                      context.camera.depth_range[1]).eval()
    with torch.no_grad(), warnings.catch_warnings():
        # the shape checks the tracer warns about are meant to freeze: H x W and batch 1
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        traced = torch.jit.trace(step, example_inputs(contract, memory), check_trace=False)
    meta = export_metadata(policy, contract, memory)
    buffer = io.BytesIO()
    torch.jit.save(traced, buffer, _extra_files={EXTRA_FILE: json.dumps(meta)})
    atomic_write_bytes(Path(out), buffer.getvalue())
    return meta


def export_metadata(policy, contract: Contract, memory: torch.Tensor) -> dict:
    return {
        "format": EXPORT_VERSION,
        "policy": policy.kind,
        "inputs": ["rgb", "depth", "gps", "compass", "objectgoal", "prev_action", "step", "memory"],
        "outputs": ["logits", "memory", "goal", "goal_area"],
        "memory_shape": list(memory.shape),
        "none_action": int(policy.model.config.num_actions),
        "lidar_guard_m": float(policy.guard.range_m) if policy.guard is not None else 0.0,
        # what the evaluated policy does with the outputs (rimbench.policies.learned): moves
        # drawn from the logits (the stop too with sample_stop), a stop only while goal >=
        # stop_gate, goal_area >= stop_area and its softmax mass >= stop_threshold (0: off), no
        # turn undone before a forward move with no_reversal
        "sample": policy.sample, "sample_stop": policy.sample_stop, "stop_gate": policy.stop_gate,
        "stop_area": policy.stop_area,
        "stop_threshold": policy.stop_threshold, "no_reversal": policy.no_reversal,
        "robot_radius": float(contract.robot_radius),
        "lidar_angles": list(contract.lidar_angles),
        # the blocked-move rule: a move or turn that achieved under half of its command
        "forward_step_m": float(policy.context.forward_step),
        "turn_angle_deg": float(policy.context.turn_angle_deg),
        "checkpoint": Path(policy.checkpoint).name,
        "checkpoint_sha256": policy.checkpoint_sha256,
        "encoder": policy.encoder.name, "encoder_fingerprint": policy.encoder.fingerprint,
        **({"cell_head_fingerprint": policy.cell_detector.fingerprint} if policy.cell_detector else {}),
        "contract": contract.to_json(),
    }
