"""ONNX export of residual models (and agent policies) with everything the plant does around them.

A residual model of phevcal runs inside the plant as a *free-running stepper*: at every step it
appends the row ``[features(k), residual(k-1)]`` to its history of the last M rows, standardises
the window with the training-set scaler, predicts the standardised residual and un-scales it.
The exported graph does all of that, so that a host only keeps the history as state:

inputs
  ``x``           (N, F)        the F features of this step, in the order of ``features`` (metadata)
  ``history_in``  (N, M-1, F+1) the previous M-1 rows of the window
  ``y_prev``      (N, 1)        the residual predicted at the previous step
outputs
  ``residual``    (N,)          the residual of this step, in the target's unit
  ``history_out`` (N, M-1, F+1) the history to feed back next step

At reset (phevcal.residual.windows.HistoryBuffer) the history is M-1 copies of
``[x(0), 0]`` and ``y_prev`` = 0. All arithmetic is float64 where phevcal's is; the torch
recurrent nets compute in float32 inside, as they do in phevcal. Metadata (``metadata_props``):
target, unit, features, n_history, family, phevcal version, reset rule.
"""

from __future__ import annotations

import io
import json

import numpy as np

from phevcal.errors import PhevcalError

OPSET = 17
ML_OPSET = 3


def _meta(model, d: dict):
    for k, v in d.items():
        p = model.metadata_props.add()
        p.key, p.value = k, v if isinstance(v, str) else json.dumps(v)
    return model


def _sklearn_core(est, n_flat: int):
    """ONNX of the scikit-learn model on the flat standardised window, float64 throughout."""
    if est.family == "svm":
        return _svr_core(est.model_, n_flat)
    from skl2onnx import to_onnx
    from skl2onnx.common.data_types import DoubleTensorType

    return to_onnx(est.model_, initial_types=[("flat", DoubleTensorType([None, n_flat]))],
                   target_opset={"": OPSET, "ai.onnx.ml": ML_OPSET})


def _svr_core(svr, n_flat: int):
    """RBF-kernel SVR in standard float64 ops.

    onnxruntime implements ai.onnx.ml.SVMRegressor (what skl2onnx emits) for float32 only, which
    would cost the 1e-5 agreement; the kernel expansion y = sum_i a_i exp(-g |x - s_i|^2) + b is
    written out with MatMul/Exp instead (|x - s|^2 = |x|^2 - 2 x.s + |s|^2).
    """
    from onnx import TensorProto, helper, numpy_helper

    if svr.kernel != "rbf":
        raise PhevcalError(f"SVR kernel '{svr.kernel}' has no ONNX exporter here", fix="use the RBF kernel")
    sv = np.asarray(svr.support_vectors_, np.float64)
    a = np.asarray(svr.dual_coef_, np.float64).reshape(-1, 1)
    gamma = float(svr._gamma)
    inits = [numpy_helper.from_array(sv.T.copy(), "svr_svT"),
             numpy_helper.from_array((sv ** 2).sum(axis=1).reshape(1, -1), "svr_ss"),
             numpy_helper.from_array(a, "svr_a"),
             numpy_helper.from_array(np.asarray(svr.intercept_, np.float64).reshape(1, 1), "svr_b"),
             numpy_helper.from_array(np.array([-gamma], np.float64), "svr_neg_gamma"),
             numpy_helper.from_array(np.array([2.0], np.float64), "svr_two"),
             numpy_helper.from_array(np.array([1], np.int64), "svr_axes")]
    nodes = [helper.make_node("Mul", ["flat", "flat"], ["svr_x2"]),
             helper.make_node("ReduceSum", ["svr_x2", "svr_axes"], ["svr_xx"], keepdims=1),
             helper.make_node("MatMul", ["flat", "svr_svT"], ["svr_xs"]),
             helper.make_node("Mul", ["svr_xs", "svr_two"], ["svr_2xs"]),
             helper.make_node("Sub", ["svr_xx", "svr_2xs"], ["svr_t"]),
             helper.make_node("Add", ["svr_t", "svr_ss"], ["svr_d2"]),
             helper.make_node("Mul", ["svr_d2", "svr_neg_gamma"], ["svr_e"]),
             helper.make_node("Exp", ["svr_e"], ["svr_k"]),
             helper.make_node("MatMul", ["svr_k", "svr_a"], ["svr_ka"]),
             helper.make_node("Add", ["svr_ka", "svr_b"], ["svr_out"])]
    graph = helper.make_graph(nodes, "svr_rbf", [helper.make_tensor_value_info("flat", TensorProto.DOUBLE, ["N", n_flat])],
                              [helper.make_tensor_value_info("svr_out", TensorProto.DOUBLE, ["N", 1])],
                              initializer=inits)
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="phevcal")
    m.ir_version = 8
    return m


def _residual_sklearn(est):
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    M, C = int(est.n_history_), int(est.n_channels_)
    F = C - 1
    core = _sklearn_core(est, M * C)
    g = core.graph
    core_in, core_out = g.input[0].name, g.output[0].name
    inits = [
        numpy_helper.from_array(np.asarray(est.x_mean_, np.float64).reshape(1, 1, C), "phv_x_mean"),
        numpy_helper.from_array(np.asarray(est.x_std_, np.float64).reshape(1, 1, C), "phv_x_std"),
        numpy_helper.from_array(np.array([est.y_mean_], np.float64), "phv_y_mean"),
        numpy_helper.from_array(np.array([est.y_std_], np.float64), "phv_y_std"),
        numpy_helper.from_array(np.array([-1, M * C], np.int64), "phv_flat_shape"),
        numpy_helper.from_array(np.array([-1], np.int64), "phv_vec_shape"),
        numpy_helper.from_array(np.array([1], np.int64), "phv_axis1"),
        numpy_helper.from_array(np.array([1], np.int64), "phv_start1"),
        numpy_helper.from_array(np.array([M], np.int64), "phv_endM"),
    ]
    pre = [
        helper.make_node("Concat", ["x", "y_prev"], ["phv_row"], axis=1),
        helper.make_node("Unsqueeze", ["phv_row", "phv_axis1"], ["phv_row3"]),
        helper.make_node("Concat", ["history_in", "phv_row3"], ["phv_window"], axis=1),
        helper.make_node("Sub", ["phv_window", "phv_x_mean"], ["phv_centred"]),
        helper.make_node("Div", ["phv_centred", "phv_x_std"], ["phv_scaled"]),
        helper.make_node("Reshape", ["phv_scaled", "phv_flat_shape"], [core_in]),
        helper.make_node("Slice", ["phv_window", "phv_start1", "phv_endM", "phv_axis1"], ["history_out"]),
    ]
    post = [
        helper.make_node("Reshape", [core_out, "phv_vec_shape"], ["phv_ys"]),
        helper.make_node("Mul", ["phv_ys", "phv_y_std"], ["phv_yu"]),
        helper.make_node("Add", ["phv_yu", "phv_y_mean"], ["residual"]),
    ]
    graph = helper.make_graph(
        pre + list(g.node) + post, f"phevcal_residual_{est.family}",
        [helper.make_tensor_value_info("x", TensorProto.DOUBLE, ["N", F]),
         helper.make_tensor_value_info("history_in", TensorProto.DOUBLE, ["N", M - 1, C]),
         helper.make_tensor_value_info("y_prev", TensorProto.DOUBLE, ["N", 1])],
        [helper.make_tensor_value_info("residual", TensorProto.DOUBLE, ["N"]),
         helper.make_tensor_value_info("history_out", TensorProto.DOUBLE, ["N", M - 1, C])],
        initializer=inits + list(g.initializer))
    model = helper.make_model(graph, opset_imports=list(core.opset_import), producer_name="phevcal")
    model.ir_version = core.ir_version
    onnx.checker.check_model(model)
    return model


def _residual_torch(est):
    import onnx
    import torch

    M, C = int(est.n_history_), int(est.n_channels_)
    F = C - 1

    class Step(torch.nn.Module):
        def __init__(self, net):
            super().__init__()
            self.net = net
            self.register_buffer("x_mean", torch.as_tensor(est.x_mean_, dtype=torch.float64).reshape(1, 1, C))
            self.register_buffer("x_std", torch.as_tensor(est.x_std_, dtype=torch.float64).reshape(1, 1, C))
            self.y_mean, self.y_std = float(est.y_mean_), float(est.y_std_)

        def forward(self, x, history_in, y_prev):
            row = torch.cat([x, y_prev], dim=1).unsqueeze(1)
            window = torch.cat([history_in, row], dim=1)
            z = ((window - self.x_mean) / self.x_std).to(torch.float32)
            y = self.net(z).to(torch.float64) * self.y_std + self.y_mean
            return y, window[:, 1:, :]

    wrapper = Step(est.net_).eval()
    args = (torch.zeros(2, F, dtype=torch.float64), torch.zeros(2, M - 1, C, dtype=torch.float64),
            torch.zeros(2, 1, dtype=torch.float64))
    buf = io.BytesIO()
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(wrapper, args, buf, input_names=["x", "history_in", "y_prev"],
                          output_names=["residual", "history_out"], opset_version=OPSET, dynamo=False,
                          dynamic_axes={"x": {0: "N"}, "history_in": {0: "N"}, "y_prev": {0: "N"},
                                        "residual": {0: "N"}, "history_out": {0: "N"}})
    model = onnx.load_from_string(buf.getvalue())
    onnx.checker.check_model(model)
    return model


def residual_to_onnx(est, *, target: str = "", unit: str = "", features=(), gated: bool = False):
    """The ONNX model (onnx.ModelProto) of a fitted phevcal residual estimator (see module doc)."""
    if not hasattr(est, "x_mean_"):
        raise PhevcalError("the residual model is not fitted", fix="fit it (phevcal fit-residual) first")
    fam = getattr(est, "family", "")
    if fam in ("svm", "mlp"):
        model = _residual_sklearn(est)
    elif fam in ("rnn", "lstm"):
        model = _residual_torch(est)
    else:
        raise PhevcalError(f"no ONNX exporter for residual family '{fam}'", fix="use svm, mlp, rnn or lstm")
    if gated:
        model = _add_gate(model)
    import phevcal

    return _meta(model, {"phevcal_kind": "residual", "target": target, "unit": unit, "family": fam,
                         "features": list(features), "n_history": int(est.n_history_), "gated": bool(gated),
                         "phevcal_version": getattr(phevcal, "__version__", "0"),
                         "reset": "history_in = M-1 copies of [x(0), 0]; y_prev = 0",
                         "gating": "fuel: apply only while the engine runs; corrected rate clipped at 0"
                         if gated else "none"})


def _add_gate(model):
    """Gated (fuel) models: input ``gate`` (N,) bool; residual = gate ? residual : 0 (also what is fed back)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    g = model.graph
    for node in g.node:
        for i, o in enumerate(node.output):
            if o == "residual":
                node.output[i] = "phv_residual_raw"
    g.initializer.append(numpy_helper.from_array(np.array([0.0], np.float64), "phv_zero"))
    g.node.append(helper.make_node("Where", ["gate", "phv_residual_raw", "phv_zero"], ["residual"]))
    g.input.append(helper.make_tensor_value_info("gate", TensorProto.BOOL, ["N"]))
    onnx.checker.check_model(model)
    return model


class OnnxResidualStepper:
    """Free-running stepper over an exported residual graph (the host's side of the contract)."""

    def __init__(self, model, batch: int = 1):
        self.sess = session(model)
        meta = {p.key: p.value for p in model.metadata_props}
        self.M = int(json.loads(meta["n_history"]))
        self.gated = json.loads(meta.get("gated", "false"))
        self.F = self.sess.get_inputs()[0].shape[1]
        self.B = int(batch)
        self.reset()

    def reset(self):
        self.hist = None
        self.y_prev = np.zeros((self.B, 1))

    def step(self, x, gate=None) -> np.ndarray:
        x = np.asarray(x, np.float64).reshape(self.B, self.F)
        if self.hist is None:
            first = np.concatenate([x, np.zeros((self.B, 1))], axis=1)
            self.hist = np.repeat(first[:, None, :], self.M - 1, axis=1)
        feeds = {"x": x, "history_in": self.hist, "y_prev": self.y_prev}
        if self.gated:
            feeds["gate"] = np.ones(self.B, bool) if gate is None else np.asarray(gate, bool).reshape(self.B)
        y, self.hist = self.sess.run(None, feeds)
        self.y_prev = y.reshape(self.B, 1)
        return y


def session(model):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    return ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])


def run_residual_windows(sess, W: np.ndarray) -> np.ndarray:
    """Predict from full windows (N, M, F+1) through the stepper graph (for checks)."""
    W = np.asarray(W, np.float64)
    F = W.shape[2] - 1
    feeds = {"x": W[:, -1, :F], "history_in": W[:, :-1, :], "y_prev": W[:, -1, F:]}
    if any(i.name == "gate" for i in sess.get_inputs()):
        feeds["gate"] = np.ones(W.shape[0], bool)
    res, _ = sess.run(None, feeds)
    return res


def residual_max_error(model, est, W) -> float:
    """max |onnxruntime - estimator.predict| over windows W."""
    return float(np.max(np.abs(run_residual_windows(session(model), W) - est.predict(W))))


# ------------------------------------------------------------------------------------------ policies


def policy_to_onnx(policy, manifest: dict):
    """ONNX of an agent's deterministic policy (SB3 TD3 actor): obs (N, D) float32 -> action (N, 1) float32
    in the action's own unit (lambda, or engine power kW), the [-1, 1] -> [low, high] scaling inside."""
    import warnings

    import onnx
    import torch

    model = policy.model
    actor = model.policy.actor
    lo = torch.as_tensor(np.asarray(model.action_space.low, np.float32))
    hi = torch.as_tensor(np.asarray(model.action_space.high, np.float32))
    dim = int(manifest["observation_dim"])

    class Act(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.actor = actor
            self.register_buffer("lo", lo)
            self.register_buffer("hi", hi)

        def forward(self, obs):
            a = self.actor(obs)  # tanh-squashed, in [-1, 1]
            a = torch.clamp(a, -1.0, 1.0)
            return self.lo + 0.5 * (a + 1.0) * (self.hi - self.lo)

    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(Act().eval(), (torch.zeros(1, dim, dtype=torch.float32),), buf, input_names=["obs"],
                          output_names=["action"], opset_version=OPSET, dynamo=False,
                          dynamic_axes={"obs": {0: "N"}, "action": {0: "N"}})
    m = onnx.load_from_string(buf.getvalue())
    onnx.checker.check_model(m)
    import phevcal

    return _meta(m, {"phevcal_kind": "policy", "strategy": manifest["strategy"],
                     "action": "lambda (-)" if manifest["strategy"] == "rl-ecms" else "engine power (kW)",
                     "observation": "see phevcal.env.envs (RL-ECMS: Eq. 24, normalised)",
                     "manifest": json.dumps(manifest, default=str),
                     "phevcal_version": getattr(phevcal, "__version__", "0")})


def policy_errors(model, policy, obs: np.ndarray, half_range: float = 1.0) -> tuple[float, float]:
    """(max |onnx - original| in the action's unit, the same divided by the action's half-range).

    The second is the error in the policy's own normalised action space [-1, 1] (the TD3 actor's
    tanh output, which SB3 then maps onto [low, high]); both graphs compute in float32, so for an
    engine-power action (0..120 kW: half-range 60 kW) one float32 ulp of the actor output is already
    ~1e-5 kW. The export check uses the normalised error."""
    sess = session(model)
    got = sess.run(None, {"obs": np.asarray(obs, np.float32)})[0].reshape(-1).astype(np.float64)
    ref = np.array([float(np.asarray(policy(o), float).reshape(-1)[0]) for o in np.asarray(obs, np.float32)])
    d = float(np.max(np.abs(got - ref)))
    return d, d / float(half_range)


def policy_max_error(model, policy, obs: np.ndarray) -> float:
    return policy_errors(model, policy, obs)[0]
