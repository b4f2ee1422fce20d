"""ONNX export of the deterministic policy: ``drl-maca export-onnx MODEL_DIR [--out FILE]``.

The graph is built directly with ``onnx.helper`` from the saved weights (no tracing, no
exporter dependency). Inputs are the *raw* observations, the saved normaliser is explicit ops::

    inputs : scans float32 [N, frames, beams] (m), goal float32 [N, 2], vel float32 [N, 2]
    s = Clip((scans - scan_mean) / scan_std, -clip, clip)      (same for goal, vel)
    Unsqueeze Conv(1x5,s2) Relu Conv(1x3,s2) Relu Flatten Gemm(256) Relu
    Concat(normalised goal, vel) Gemm(128) Relu Gemm(2)
    -> Tanh -> * [g v_max/2, w_max] + [g v_max/2, 0]
        (= [sigmoid * g v_max, tanh * w_max] with the first head row halved, g the policy's
        ``v_gain``; for g <= 1 always inside [0, v_max] x [-w_max, w_max], so it is the clipped
        action mean; for g > 1 a final Min with [v_max, w_max] clips v)
    output : action float32 [N, 2]

Non-finite input rows are *not* handled inside the graph (a NaN row gives a NaN action);
:class:`drl_maca.rl.policy.LearnedPolicy` handles them before and after running it. The export
is verified against the torch model on random and edge-case inputs (max |diff| <= 1e-5).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional

import numpy as np

#: ONNX opset and IR version written (old enough for the ONNX Runtime of ROS machines).
OPSET = 17
IR_VERSION = 8
#: Tolerance of the post-export check (max absolute action difference).
VERIFY_ATOL = 1e-5


def build_onnx(policy, normalizer, clip_mean: bool = True):
    """``onnx.ModelProto`` of the deterministic actor of ``policy`` with ``normalizer`` folded in.

    Args:
        policy: a :class:`~drl_maca.rl.network.PolicyNet`.
        normalizer: its :class:`~drl_maca.rl.normalizer.ObsNormalizer`.
        clip_mean: clip the mean to the action bounds (the deterministic action). False gives
            ``policy``'s own mean, which passes v_max where ``v_gain`` > 1: the mean of the
            Gaussian that training samples from (:mod:`drl_maca.rl.rollout`).
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    sd = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in policy.state_dict().items()}
    p = normalizer.transform_params()
    f32 = np.float32
    # sigmoid(x) = (1 + tanh(x / 2)) / 2, so one Tanh gives both means:
    # mean = tanh(head(h) * [1/2, 1]) * [v_max/2, w_max] + [v_max/2, 0]. The first head row is
    # halved (exact in binary), and c * t + c with |t| <= 1 stays inside [0, 2c] in float32,
    # so the mean is inside the action bounds without a separate clip (v_gain <= 1).
    half_v = 0.5 * policy.v_gain * policy.v_max
    head_w, head_b = sd["head.weight"].copy(), sd["head.bias"].copy()
    head_w[0] *= 0.5
    head_b[0] *= 0.5
    inits = {
        "scan_mean": p["scan"][0], "scan_std": p["scan"][1],
        "gv_mean": np.concatenate([p["goal"][0], p["vel"][0]]),
        "gv_std": np.concatenate([p["goal"][1], p["vel"][1]]),
        "clip_lo": np.array(-normalizer.clip, f32), "clip_hi": np.array(normalizer.clip, f32),
        "axis_2": np.array([2], np.int64),
        "conv1_w": sd["conv1.weight"][:, :, None, :], "conv1_b": sd["conv1.bias"],
        "conv2_w": sd["conv2.weight"][:, :, None, :], "conv2_b": sd["conv2.bias"],
        "fc1_w": sd["fc1.weight"], "fc1_b": sd["fc1.bias"],
        "fc2_w": sd["fc2.weight"], "fc2_b": sd["fc2.bias"],
        "head_w": head_w, "head_b": head_b,
        "mean_scale": np.array([half_v, policy.w_max], f32),
        "mean_offset": np.array([half_v, 0.0], f32),
    }
    inverse = normalizer.inverse_floor is not None
    if inverse:  # the inverse-range channels: 1 / max(r, floor), normalised, after the ranges
        inits.update({"inv_floor": np.array(normalizer.inverse_floor, f32),
                      "inv_mean": p["scan_inv"][0], "inv_std": p["scan_inv"][1]})
    clip_v = clip_mean and policy.v_gain > 1  # the mean reaches past v_max: clip it
    if clip_v:
        inits["act_hi"] = np.array([policy.v_max, policy.w_max], f32)
    n = helper.make_node
    nodes = [
        n("Sub", ["scans", "scan_mean"], ["scan_c"]),
        n("Div", ["scan_c", "scan_std"], ["scan_z"]),
        n("Clip", ["scan_z", "clip_lo", "clip_hi"], ["scan_r" if inverse else "scan_n"]),
    ]
    if inverse:
        nodes += [
            n("Max", ["scans", "inv_floor"], ["inv_m"]),
            n("Reciprocal", ["inv_m"], ["inv"]),
            n("Sub", ["inv", "inv_mean"], ["inv_c"]),
            n("Div", ["inv_c", "inv_std"], ["inv_z"]),
            n("Clip", ["inv_z", "clip_lo", "clip_hi"], ["inv_n"]),
            n("Concat", ["scan_r", "inv_n"], ["scan_n"], axis=1),
        ]
    nodes += [
        n("Concat", ["goal", "vel"], ["gv"], axis=1),
        n("Sub", ["gv", "gv_mean"], ["gv_c"]),
        n("Div", ["gv_c", "gv_std"], ["gv_z"]),
        n("Clip", ["gv_z", "clip_lo", "clip_hi"], ["gv_n"]),
        # 1-D convolutions as (1 x k) 2-D ones: ONNX Runtime runs 2-D convolutions in its
        # blocked NCHWc layout, ~2-3x faster here than its 1-D path.
        n("Unsqueeze", ["scan_n", "axis_2"], ["scan_4d"]),
        n("Conv", ["scan_4d", "conv1_w", "conv1_b"], ["c1"], kernel_shape=[1, 5], strides=[1, 2]),
        n("Relu", ["c1"], ["r1"]),
        n("Conv", ["r1", "conv2_w", "conv2_b"], ["c2"], kernel_shape=[1, 3], strides=[1, 2]),
        n("Relu", ["c2"], ["r2"]),
        n("Flatten", ["r2"], ["flat"], axis=1),
        n("Gemm", ["flat", "fc1_w", "fc1_b"], ["h1"], transB=1),
        n("Relu", ["h1"], ["r3"]),
        n("Concat", ["r3", "gv_n"], ["cat"], axis=1),
        n("Gemm", ["cat", "fc2_w", "fc2_b"], ["h2"], transB=1),
        n("Relu", ["h2"], ["r4"]),
        n("Gemm", ["r4", "head_w", "head_b"], ["out"], transB=1),
        n("Tanh", ["out"], ["t"]),
        n("Mul", ["t", "mean_scale"], ["ts"]),
        n("Add", ["ts", "mean_offset"], ["mean" if clip_v else "action"]),
    ]
    if clip_v:
        nodes.append(n("Min", ["mean", "act_hi"], ["action"]))
    inputs = [
        helper.make_tensor_value_info("scans", TensorProto.FLOAT,
                                      ["N", policy.frames, policy.num_beams]),
        helper.make_tensor_value_info("goal", TensorProto.FLOAT, ["N", 2]),
        helper.make_tensor_value_info("vel", TensorProto.FLOAT, ["N", 2]),
    ]
    outputs = [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["N", 2])]
    graph = helper.make_graph(nodes, "drl_maca_policy", inputs, outputs,
                              initializer=[numpy_helper.from_array(np.ascontiguousarray(v), k)
                                           for k, v in inits.items()])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="drl_maca")
    model.ir_version = IR_VERSION
    model.doc_string = ("drl_maca deterministic policy (Long et al. 2018): raw scans [m], goal "
                        "(dist m, angle rad), vel (v m/s, w rad/s) -> clipped action mean (v, w)")
    onnx.checker.check_model(model)
    return model


def make_session(model_bytes: bytes, threads: Optional[int] = None,
                 allow_spinning: bool = False):
    """ONNX Runtime CPU session tuned for small batches (see ``drl-maca bench policy``).

    * all graph optimisations (the NCHWc layout of the convolutions needs ``ORT_ENABLE_ALL``);
    * sequential execution, one inter-op thread (the graph is a chain);
    * ``threads`` intra-op threads (None: ONNX Runtime's default, one per physical core);
    * worker threads do not spin between calls by default. Spinning cut the 10-robot median
      from ~0.41-0.47 ms to ~0.26-0.34 ms on the 2-core machine, but a spinning worker burns a
      whole core between calls (20.1 ms of CPU during a 20 ms pause after a call, vs 0.08 ms),
      which the simulator or the other robots' nodes need, and its p90 rose to ~4.4 ms
      whenever the cores were shared.
    """
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.inter_op_num_threads = 1
    if threads is not None:
        so.intra_op_num_threads = int(threads)
    so.add_session_config_entry("session.intra_op.allow_spinning",
                                "1" if allow_spinning else "0")
    so.log_severity_level = 3
    return ort.InferenceSession(model_bytes, sess_options=so, providers=["CPUExecutionProvider"])


def verification_inputs(policy, normalizer, n: int = 16, seed: int = 0):
    """Random and edge-case raw observations for checking a backend against torch."""
    rng = np.random.default_rng(seed)
    f, b = policy.frames, policy.num_beams
    scans = rng.uniform(0.0, 4.0, (n, f, b)).astype(np.float32)
    goal = np.stack([rng.uniform(0.0, 10.0, n), rng.uniform(-np.pi, np.pi, n)], 1)
    vel = np.stack([rng.uniform(0.0, 1.0, n), rng.uniform(-1.0, 1.0, n)], 1)
    goal, vel = goal.astype(np.float32), vel.astype(np.float32)
    if n >= 4:  # extremes: all-zero scans, far goal, values far outside the clip range
        scans[0] = 0.0
        goal[1] = (1e3, 3.0)
        scans[2] = 1e4
        vel[3] = (-1e3, 1e3)
    return scans, goal, vel


def verify_session(session, policy, normalizer, n: int = 16, seed: int = 0) -> float:
    """Max |onnx - torch| of the action over :func:`verification_inputs`."""
    from .policy import reference_actions

    scans, goal, vel = verification_inputs(policy, normalizer, n, seed)
    ref = reference_actions(policy, normalizer, scans, goal, vel)
    out = session.run(["action"], {"scans": scans, "goal": goal, "vel": vel})[0]
    return float(np.max(np.abs(out - ref)))


def export_onnx(model_dir, out=None) -> dict:
    """Export ``model_dir`` to ONNX (default ``model_dir/policy.onnx``) and verify it.

    Returns a dict with the output path, the verification error and the file size.
    Raises :class:`~drl_maca.rl.model_io.ModelFormatError` for a bad model and
    ``RuntimeError`` if the exported graph disagrees with torch by more than 1e-5.
    """
    from .model_io import _atomic_write, load_model

    loaded = load_model(model_dir)
    model = build_onnx(loaded.policy, loaded.normalizer)
    data = model.SerializeToString()
    err = verify_session(make_session(data), loaded.policy, loaded.normalizer)
    if not err <= VERIFY_ATOL:
        raise RuntimeError(f"ONNX export disagrees with torch: max |diff| = {err:.3g} > "
                           f"{VERIFY_ATOL}")
    out_path = Path(out) if out is not None else Path(model_dir) / "policy.onnx"
    out_path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write(out_path, data)
    return {"out": str(out_path), "max_abs_diff": err, "bytes": len(data), "opset": OPSET}


def main(argv: Optional[list] = None) -> int:
    parser = argparse.ArgumentParser(
        prog="drl-maca export-onnx",
        description="Export a trained model's deterministic policy (normaliser included) to "
                    "ONNX and verify it against torch.")
    parser.add_argument("model_dir", help="model directory (model.json + model.safetensors)")
    parser.add_argument("--out", default=None,
                        help="output .onnx file (default MODEL_DIR/policy.onnx)")
    args = parser.parse_args(argv)
    from .model_io import ModelFormatError

    try:
        res = export_onnx(args.model_dir, args.out)
    except ModelFormatError as e:
        print(f"drl-maca export-onnx: {e}", file=sys.stderr)
        return 2
    except RuntimeError as e:
        print(f"drl-maca export-onnx: {e}", file=sys.stderr)
        return 1
    print(f"wrote {res['out']} ({res['bytes']} bytes, opset {res['opset']}); "
          f"max |onnx - torch| = {res['max_abs_diff']:.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
