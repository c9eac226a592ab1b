"""The spiking actor as a NIR graph (the Neuromorphic Intermediate Representation, package ``nir`` 1.0.x), both
ways: :func:`spec_to_graph` writes an actor's graph, :func:`graph_to_spec` reads a graph — ours or another
stack's — into the :class:`~neuromorphic_coproc.network.SpikingActorSpec` the chip runs, refusing any node it
cannot run with the node's name and why. numpy and ``nir`` only (``nir`` is imported when a function needs it:
``pip install 'neurehab[nir]'``); the dock's ``neurehab export --format nir`` and the chip's ``neurehab coproc
import-nir`` (:mod:`neuromorphic_coproc.nir_cli`) both go through here, so the layout is written once.

## The graph
One NIR evaluation is one time step t. Nodes (names as written)::

    input ─► fc0 ─► lif0 ─► fc1 ─► lif1 ─► … ─► fc{L-1} ─► lif{L-1} ─► decoder ─► output
             Affine  LIF     Affine  LIF                      LIF        Affine

``fc{l}`` holds layer l's weights and bias (float32, as trained), ``lif{l}`` its neurons (a ``LIF``, or an
``IF`` where clamp(β) = 1), ``decoder`` the two OWS decoders stacked in one ``Affine``: rows ``0..A-1`` the
mean, rows ``A..2A-1`` the raw log-std (one output node, because nirtorch 2.6 never returns from a graph with
two; docs/nir.md). Direct encoding: the input node's value is the same at every time step of an RL step.

## Discretisation (NIR's continuous-time neurons ↔ the chip's, :mod:`neuromorphic_coproc.network`)
NIR's LIF is ``τ·dv/dt = (v_leak − v) + R·I``, spike ``z = 1[v > v_th]``, then ``v ← v_reset`` where z = 1.
Forward Euler over one step dt with the input held over the step, v' the potential after the reset::

    v[t]  = v'[t−1] + (dt/τ)·(v_leak − v'[t−1] + R·I[t])
          = (1 − dt/τ)·v'[t−1] + (dt·R/τ)·I[t] + (dt/τ)·v_leak
    z[t]  = 1[v[t] > v_th],      v'[t] = z[t]·v_reset + (1 − z[t])·v[t]

The chip (snnTorch's ``Leaky(reset_mechanism="zero")`` with ``reset_delay=True``) computes
``H[t] = β·(1 − S[t−1])·H[t−1] + I[t]``, ``S[t] = 1[H[t] > V_th]``, I[t] = W·s[t] + b. With v = H and
v_reset = 0, ``(1 − z[t−1])·v[t−1]`` is ``v'[t−1]``, so the two are the same map when::

    β = 1 − dt/τ   ⇔   τ = dt / (1 − β)            (0 ≤ clamp(β) < 1; β = 0 ↔ τ = dt)
    dt·R/τ = 1     ⇔   R = τ / dt = 1 / (1 − β)
    v_leak = 0,  v_reset = 0,  v_th = V_th

and where clamp(β) = 1 (no leak, τ = ∞) NIR's ``IF``, ``dv/dt = R·I``, gives ``v[t] = v'[t−1] + dt·R·I[t]``,
so ``R = 1/dt``. **Reset timing**: the chip zeroes a membrane one step after its spike, from the stored
potential (R[t] = 1[H[t−1] > V_th]); NIR zeroes it at once. Both read the same comparison of the same
potential, so every spike and every potential v[t] agree for any V_th; only the value *stored between* two
steps differs (NIR's v' is 0 where a neuron fired, the chip keeps H). SLeaky's carry H ← max(H, 0) and NIR's
max(v', 0) lead to the same next potential too: a neuron that fired is zeroed by either. We write
``dt = 1e-4`` (:data:`DEFAULT_DT`, the value snnTorch's ``export_to_nir`` and ``import_from_nir`` fix), τ and R
in float64, so ``float32(1 − dt/τ)`` gives back the trained float32 β bit for bit (β = 0 and every
β ≥ 2^-28; a smaller β, a membrane keeping less than 4e-9 of itself, comes back within 1e-16).

Reading another stack's graph, a gain ``g = dt·R/τ`` (``dt·R`` for IF) that is not 1 in float32 and a
nonzero v_leak are folded into the incoming weights, ``W' = g·W``, ``b' = g·b + (dt/τ)·v_leak`` (rounded to
float32 once; exact only where g = 1 and v_leak = 0). τ and v_th must be one value per layer (the chip holds
one β and one V_th per layer), v_reset must be 0, τ ≥ dt (β ≥ 0). A leaky integrator (``LI``) after the
decoder is accepted only where it passes its input through (τ = dt, dt·R/τ = 1, v_leak = 0): the chip's
decoders read spikes or their rate, not a filtered trace. A foreign graph's dt is the caller's (snnTorch's
1e-4 by default; Norse's ``from_nir`` uses 1e-3).

## What NIR cannot express: the graph's metadata (:class:`NirKey`)
An RL step runs K time steps of the graph: ``K = T`` on an episode's first RL step, ``K = τ_cut`` (the SPTTQ
cut-off, ``neurehab.tau``) on later ones, or fewer under the early exit (``neurehab.early_exit_eps``,
``neurehab.early_exit_m``: the rule of :class:`~neuromorphic_coproc.network.EarlyExit`, tested on the
decoder's mean rows at every time step). ``neurehab.neuron`` ``leaky``: every state zero before each RL step;
``sleaky``: states carried across RL steps with negatives cleared (max(·, 0)), zero at an episode's reset.
``neurehab.readout`` ``last``: the mean is the decoder's output at t = K; ``rate``: its average over
t = 1..K (the decoder is affine, so this is W·r_L[K] + b, the rate readout, up to float rounding: the chip
divides the spike counts first). Before the input node ``x' = (obs − neurehab.obs_offset)·neurehab.obs_scale``;
after it ``action = tanh(mean)·neurehab.action_scale + neurehab.action_bias``. ``neurehab.meta.<key>`` carry the
image's own metadata (``env``, ``algo``, ``run``).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from neuromorphic_coproc.errors import NirError, SpecError
from neuromorphic_coproc.network import EarlyExit, HiddenLayer, NeuronKind, Readout, SpikingActorSpec

DEFAULT_DT: float = 1e-4
"""The time step the graph's τ and R are written for: snnTorch's fixed dt (export_to_nir, import_from_nir)."""
LAYOUT_VERSION: int = 1
"""``neurehab.layout``: the version of the node layout and metadata keys above."""
DECODER_ROWS: str = "mean,log_std"
"""``neurehab.decoder``: the decoder node's row blocks, in order (A rows each)."""
INSTALL_HINT = "install it with pip install 'neurehab[nir]'"


class NirKey(enum.StrEnum):
    """The graph-level metadata keys (module docstring), each a value NIR's nodes cannot express."""

    LAYOUT = "neurehab.layout"
    DT = "neurehab.dt"
    T = "neurehab.T"
    TAU = "neurehab.tau"
    NEURON = "neurehab.neuron"
    READOUT = "neurehab.readout"
    EXIT_EPS = "neurehab.early_exit_eps"
    EXIT_M = "neurehab.early_exit_m"
    ACT_DIM = "neurehab.act_dim"
    DECODER = "neurehab.decoder"
    ACTION_SCALE = "neurehab.action_scale"
    ACTION_BIAS = "neurehab.action_bias"
    OBS_OFFSET = "neurehab.obs_offset"
    OBS_SCALE = "neurehab.obs_scale"


META_PREFIX = "neurehab.meta."
"""Prefix of the keys carrying the spec's own metadata (``neurehab.meta.env`` …)."""


class NodeName(enum.StrEnum):
    """Names of the fixed nodes :func:`spec_to_graph` writes (layers are ``fc{l}`` / ``lif{l}``)."""

    INPUT = "input"
    DECODER = "decoder"
    OUTPUT = "output"


def fc_name(layer: int) -> str:
    return f"fc{layer}"


def lif_name(layer: int) -> str:
    return f"lif{layer}"


def nir_module() -> Any:
    """The ``nir`` package, or :class:`NirError` saying how to install it."""
    try:
        import nir  # noqa: PLC0415 - an optional extra, imported where it is needed
    except ImportError:
        raise NirError(f"the 'nir' package is not installed; {INSTALL_HINT}") from None
    return nir


# ---------------------------------------------------------------------------------------------- writing
def tau_of_beta(beta_clamped: float, dt: float = DEFAULT_DT) -> float:
    """τ = dt / (1 − β) (float64) for 0 ≤ β < 1."""
    return dt / (1.0 - float(beta_clamped))


def beta_of_tau(tau: float, dt: float) -> float:
    """β = float32(1 − dt/τ), the inverse of :func:`tau_of_beta` (bit-exact for a float32 β)."""
    return float(np.float32(1.0 - dt / float(tau)))


def spec_to_graph(spec: SpikingActorSpec, dt: float = DEFAULT_DT) -> Any:
    """The actor as a ``nir.NIRGraph`` (module docstring: nodes, discretisation, metadata keys)."""
    nir = nir_module()
    if not (math.isfinite(dt) and dt > 0):
        raise NirError(f"dt must be a positive number, got {dt!r}")
    nodes: dict[str, Any] = {NodeName.INPUT.value: nir.Input(input_type={"input": np.array([spec.obs_dim])})}
    edges: list[tuple[str, str]] = []
    prev = NodeName.INPUT.value
    for i, layer in enumerate(spec.layers):
        n = layer.out_features
        nodes[fc_name(i)] = nir.Affine(weight=np.array(layer.weight, np.float32), bias=np.array(layer.bias, np.float32))
        thr = np.full(n, layer.threshold, np.float32)
        zero = np.zeros(n, np.float64)
        if layer.beta_clamped < 1.0:
            tau = np.full(n, tau_of_beta(layer.beta_clamped, dt), np.float64)
            nodes[lif_name(i)] = nir.LIF(tau=tau, r=tau / dt, v_leak=zero, v_threshold=thr, v_reset=zero.copy())
        else:  # no leak: τ = ∞ is not a LIF NIR readers accept; IF with R = 1/dt is the same map
            nodes[lif_name(i)] = nir.IF(r=np.full(n, 1.0 / dt, np.float64), v_threshold=thr, v_reset=zero)
        edges += [(prev, fc_name(i)), (fc_name(i), lif_name(i))]
        prev = lif_name(i)
    nodes[NodeName.DECODER.value] = nir.Affine(
        weight=np.concatenate([spec.mean_weight, spec.log_std_weight]).astype(np.float32),
        bias=np.concatenate([spec.mean_bias, spec.log_std_bias]).astype(np.float32))
    nodes[NodeName.OUTPUT.value] = nir.Output(output_type={"output": np.array([2 * spec.act_dim])})
    edges += [(prev, NodeName.DECODER.value), (NodeName.DECODER.value, NodeName.OUTPUT.value)]
    meta: dict[str, Any] = {
        NirKey.LAYOUT.value: LAYOUT_VERSION, NirKey.DT.value: float(dt), NirKey.T.value: spec.T,
        NirKey.TAU.value: spec.tau, NirKey.NEURON.value: spec.neuron.value, NirKey.READOUT.value: spec.readout.value,
        NirKey.ACT_DIM.value: spec.act_dim, NirKey.DECODER.value: DECODER_ROWS,
        NirKey.ACTION_SCALE.value: np.array(spec.action_scale, np.float32),
        NirKey.ACTION_BIAS.value: np.array(spec.action_bias, np.float32),
        NirKey.OBS_OFFSET.value: np.array(spec.obs_offset, np.float32),
        NirKey.OBS_SCALE.value: np.array(spec.obs_scale, np.float32),
    }
    if spec.early_exit is not None:
        meta[NirKey.EXIT_EPS.value] = float(spec.early_exit.eps)
        meta[NirKey.EXIT_M.value] = int(spec.early_exit.m)
    for k, v in spec.metadata.items():
        meta[META_PREFIX + k] = v
    return nir.NIRGraph(nodes=nodes, edges=edges, metadata=meta)


def write_graph(graph: Any, path: str | Path) -> Path:
    """``nir.write`` to ``path`` (parents made); returns the path."""
    nir = nir_module()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    nir.write(path, graph)
    return path


def read_graph(path: str | Path) -> Any:
    """``nir.read``; a missing, unreadable or malformed file is one :class:`NirError` naming it."""
    nir = nir_module()
    path = Path(path)
    if not path.is_file():
        raise NirError(f"NIR file {str(path)!r} does not exist")
    try:
        return nir.read(path)
    except Exception as exc:  # noqa: BLE001 - h5py and nir raise anything on a hostile file; one line, no traceback
        raise NirError(f"{str(path)!r} is not a readable NIR graph ({type(exc).__name__}: {exc}); "
                       "write it with nir.write (nir 1.0.x)") from None


# ---------------------------------------------------------------------------------------------- reading
def _vector(node_name: str, field: str, value: Any, n: int) -> np.ndarray:
    try:
        arr = np.asarray(value, np.float64)
        arr = np.broadcast_to(arr, (n,)) if arr.ndim == 0 else arr.reshape(-1)
    except (TypeError, ValueError) as exc:
        raise NirError(f"node {node_name!r}: {field} is not a numeric array ({exc})") from None
    if arr.shape != (n,):
        raise NirError(f"node {node_name!r}: {field} has {arr.size} entries for a layer of {n} neurons")
    if not np.all(np.isfinite(arr)):
        raise NirError(f"node {node_name!r}: {field} has NaN or infinite entries")
    return arr


def _uniform(node_name: str, field: str, arr: np.ndarray) -> float:
    if not np.all(arr == arr[0]):
        raise NirError(f"node {node_name!r}: {field} takes {np.unique(arr).size} values; the chip holds one per layer "
                       "(a per-neuron β or V_th does not map)")
    return float(arr[0])


def _matrix(node_name: str, node: Any, nir: Any) -> tuple[np.ndarray, np.ndarray]:
    """(W float64, b float64) of an Affine or Linear node."""
    try:
        w = np.asarray(node.weight, np.float64)
    except (TypeError, ValueError) as exc:
        raise NirError(f"node {node_name!r}: weight is not a numeric array ({exc})") from None
    if w.ndim != 2 or 0 in w.shape:
        raise NirError(f"node {node_name!r}: weight has shape {w.shape}; the chip's layers are dense 2-D matrices")
    b = np.zeros(w.shape[0]) if isinstance(node, nir.Linear) or node.bias is None else node.bias
    b = _vector(node_name, "bias", b, w.shape[0])
    if not np.all(np.isfinite(w)):
        raise NirError(f"node {node_name!r}: weight has NaN or infinite entries")
    return w, b


def _neuron(node_name: str, node: Any, nir: Any, n: int, dt: float) -> tuple[float, float, np.ndarray, np.ndarray]:
    """(β, V_th, gain g, leak current) of a LIF or IF node of ``n`` neurons (module docstring)."""
    thr = _uniform(node_name, "v_threshold", _vector(node_name, "v_threshold", node.v_threshold, n))
    v_reset = _vector(node_name, "v_reset", 0.0 if node.v_reset is None else node.v_reset, n)
    if np.any(v_reset != 0):
        raise NirError(f"node {node_name!r}: v_reset = {_show(v_reset)}; the chip resets a membrane to zero only")
    r = _vector(node_name, "r", node.r, n)
    if isinstance(node, nir.IF):
        return 1.0, thr, dt * r, np.zeros(n)
    tau = _uniform(node_name, "tau", _vector(node_name, "tau", node.tau, n))
    if not tau >= dt:
        raise NirError(f"node {node_name!r}: tau = {tau:g} is below dt = {dt:g} (β = 1 − dt/τ < 0); pass the dt the "
                       "graph was made for (--dt)")
    v_leak = _vector(node_name, "v_leak", node.v_leak, n)
    return beta_of_tau(tau, dt), thr, dt * r / tau, (dt / tau) * v_leak


def _show(arr: np.ndarray) -> str:
    vals = np.unique(arr)
    return f"{vals[0]:g}" if vals.size == 1 else f"{vals.size} values in [{vals.min():g}, {vals.max():g}]"


def _chain(graph: Any, nir: Any) -> list[str]:
    """The node names from the input to the output; a graph that is not one feed-forward chain is refused."""
    nodes: Mapping[str, Any] = graph.nodes
    supported = (nir.Input, nir.Output, nir.Affine, nir.Linear, nir.LIF, nir.IF, nir.LI)
    for name, node in nodes.items():
        if isinstance(node, nir.NIRGraph):
            raise NirError(f"node {name!r} is a subgraph (a recurrent or nested block); the chip runs feed-forward "
                           "layers only")
        if not isinstance(node, supported):
            raise NirError(f"node {name!r} is a {type(node).__name__}; the chip runs Affine/Linear weights, LIF/IF "
                           "neurons and a pass-through LI readout only")
    inputs = [n for n, v in nodes.items() if isinstance(v, nir.Input)]
    outputs = [n for n, v in nodes.items() if isinstance(v, nir.Output)]
    if len(inputs) != 1 or len(outputs) != 1:
        raise NirError(f"the graph has {len(inputs)} input and {len(outputs)} output nodes; the chip takes one "
                       "observation and gives one decoded vector")
    succ: dict[str, list[str]] = {n: [] for n in nodes}
    pred: dict[str, list[str]] = {n: [] for n in nodes}
    for edge in graph.edges:
        a, b = (str(x) for x in edge)
        if a not in nodes or b not in nodes:
            raise NirError(f"edge {a!r} → {b!r} names a node the graph does not have")
        succ[a].append(b)
        pred[b].append(a)
    for name in nodes:
        if len(succ[name]) > 1:
            raise NirError(f"node {name!r} feeds {len(succ[name])} nodes ({', '.join(succ[name])}); the chip runs one chain")
        if len(pred[name]) > 1:
            raise NirError(f"node {name!r} sums {len(pred[name])} inputs ({', '.join(pred[name])}); the chip runs one chain")
    order, cur = [inputs[0]], inputs[0]
    while cur != outputs[0]:
        if not succ[cur]:
            raise NirError(f"node {cur!r} leads nowhere: the input does not reach the output {outputs[0]!r}")
        cur = succ[cur][0]
        if cur in order:
            raise NirError(f"node {cur!r} is reached twice (a recurrent loop); the chip runs feed-forward layers only")
        order.append(cur)
    unused = sorted(set(nodes) - set(order))
    if unused:
        raise NirError(f"nodes {', '.join(map(repr, unused))} are not on the input → output chain")
    return order


def neuron_nodes(graph: Any) -> list[str]:
    """The names of the graph's LIF / IF nodes in input → output order (a graph that is not one feed-forward
    chain is refused as by :func:`graph_to_spec`)."""
    nir = nir_module()
    return [n for n in _chain(graph, nir) if isinstance(graph.nodes[n], (nir.LIF, nir.IF))]


def _meta_value(meta: Mapping[str, Any], key: NirKey | str) -> Any:
    v = meta.get(str(key))
    if isinstance(v, bytes):
        v = v.decode("utf8", "replace")
    if isinstance(v, np.ndarray) and v.ndim == 0:
        v = v.item()
    if isinstance(v, np.generic):
        v = v.item()
    return v


def _meta_int(meta: Mapping[str, Any], key: NirKey, default: int | None) -> int | None:
    v = _meta_value(meta, key)
    if v is None:
        return default
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not float(v).is_integer() or v < 1:
        raise NirError(f"metadata {key.value} = {v!r} is not a positive integer")
    return int(v)


def _meta_float(meta: Mapping[str, Any], key: NirKey) -> float | None:
    v = _meta_value(meta, key)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise NirError(f"metadata {key.value} = {v!r} is not a finite number")
    return float(v)


def _meta_enum(meta: Mapping[str, Any], key: NirKey, kind: type[enum.StrEnum], default: Any) -> Any:
    v = _meta_value(meta, key)
    if v is None:
        return default
    try:
        return kind(v)
    except ValueError:
        allowed = ", ".join(m.value for m in kind)
        raise NirError(f"metadata {key.value} = {v!r} is not one of {allowed}") from None


def _meta_vector(meta: Mapping[str, Any], key: NirKey, n: int, default: float) -> np.ndarray:
    v = meta.get(key.value)
    if v is None:
        return np.full(n, default, np.float32)
    try:
        arr = np.asarray(v, np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise NirError(f"metadata {key.value} is not a numeric array") from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise NirError(f"metadata {key.value} must hold {n} finite numbers, got {arr.size} ({_show(arr) if arr.size else 'none'})")
    return arr.astype(np.float32)


def graph_to_spec(graph: Any, *, dt: float | None = None, time_steps: int | None = None) -> SpikingActorSpec:
    """The chip's description of a NIR graph (module docstring), or :class:`NirError` naming the node or
    metadata key it cannot run and why.

    ``dt``: the time step the graph's τ and R were written for (default: its ``neurehab.dt``, else
    :data:`DEFAULT_DT`); ``time_steps``: T where the graph carries no ``neurehab.T``. A graph that states
    ``neurehab.dt`` or ``neurehab.T`` is read as written: an argument that disagrees is refused.
    """
    nir = nir_module()
    if not isinstance(graph, nir.NIRGraph):
        raise NirError(f"expected a NIR graph, got a single {type(graph).__name__} node")
    meta = graph.metadata if isinstance(graph.metadata, Mapping) else {}
    ours = meta.get(NirKey.LAYOUT.value) is not None
    if ours and _meta_int(meta, NirKey.LAYOUT, None) != LAYOUT_VERSION:
        raise NirError(f"metadata {NirKey.LAYOUT.value} = {_meta_value(meta, NirKey.LAYOUT)!r}: this chip reads layout "
                       f"{LAYOUT_VERSION}")
    graph_dt = _meta_float(meta, NirKey.DT)
    if graph_dt is not None and dt is not None and float(dt) != graph_dt:
        raise NirError(f"the graph states {NirKey.DT.value} = {graph_dt:g}; --dt {dt:g} disagrees (leave it out)")
    dt = graph_dt if graph_dt is not None else (DEFAULT_DT if dt is None else float(dt))
    if not (math.isfinite(dt) and dt > 0):
        raise NirError(f"dt must be a positive number, got {dt!r}")
    T = _meta_int(meta, NirKey.T, time_steps)
    if time_steps is not None and T != time_steps:
        raise NirError(f"the graph states {NirKey.T.value} = {T}; --time-steps {time_steps} disagrees (leave it out)")
    if T is None:
        raise NirError(f"the graph carries no number of time steps per RL step ({NirKey.T.value}); pass it "
                       "(--time-steps T)")
    order = _chain(graph, nir)
    weight_types, neuron_types = (nir.Affine, nir.Linear), (nir.LIF, nir.IF)
    body = order[1:-1]
    obs_dim = None
    in_type = graph.nodes[order[0]].input_type.get("input")
    if in_type is not None and np.asarray(in_type).size == 1:
        obs_dim = int(np.asarray(in_type).reshape(-1)[0])
    layers: list[HiddenLayer] = []
    i = 0
    fan_in = obs_dim
    decoder: tuple[np.ndarray, np.ndarray] | None = None
    while i < len(body):
        name, node = body[i], graph.nodes[body[i]]
        if not isinstance(node, weight_types):
            raise NirError(f"node {name!r} is a {type(node).__name__} where the chip expects an Affine or Linear layer "
                           f"(it runs Affine/Linear → LIF/IF layers, then an Affine/Linear decoder)")
        w, b = _matrix(name, node, nir)
        if fan_in is not None and w.shape[1] != fan_in:
            raise NirError(f"node {name!r}: weight takes {w.shape[1]} inputs, its input gives {fan_in}")
        nxt = graph.nodes[body[i + 1]] if i + 1 < len(body) else None
        if isinstance(nxt, neuron_types):
            beta, thr, gain, leak = _neuron(body[i + 1], nxt, nir, w.shape[0], dt)
            if not np.all(np.float32(gain) == 1) or np.any(leak != 0):  # another stack's R or v_leak: fold it in
                w, b = gain[:, None] * w, gain * b + leak
            with np.errstate(over="ignore"):  # a gain that overflows float32 is refused below, by name
                w32, b32 = w.astype(np.float32), b.astype(np.float32)
            try:
                layers.append(HiddenLayer(weight=w32, bias=b32, beta=beta, threshold=thr))
            except SpecError as exc:
                raise NirError(f"nodes {name!r} → {body[i + 1]!r}: {exc} in float32 (after the gain dt·R/τ)") from None
            fan_in = w.shape[0]
            i += 2
            continue
        decoder = (w, b)
        rest = body[i + 1:]
        if rest:
            _passthrough_li(rest[0], graph.nodes[rest[0]], nir, w.shape[0], dt)
            if len(rest) > 1:
                raise NirError(f"node {rest[1]!r} follows the decoder {name!r}; the chip's output is the decoder's")
        break
    if not layers:
        raise NirError("the graph has no spiking layer (Affine/Linear → LIF/IF) before its output")
    if decoder is None:
        raise NirError(f"the output follows the spiking layer {body[-1]!r} directly; the chip's output is an "
                       "Affine/Linear decoder of the last layer's spikes (add one, e.g. the identity)")
    return _spec(meta, ours, layers, decoder, T)


def _passthrough_li(name: str, node: Any, nir: Any, n: int, dt: float) -> None:
    if not isinstance(node, nir.LI):
        raise NirError(f"node {name!r} is a {type(node).__name__} after the decoder; the chip's output is the decoder's")
    tau = _vector(name, "tau", node.tau, n)
    r = _vector(name, "r", node.r, n)
    v_leak = _vector(name, "v_leak", node.v_leak, n)
    if np.all(np.float32(dt / tau) == 1) and np.all(np.float32(dt * r / tau) == 1) and np.all(v_leak == 0):
        return
    raise NirError(f"node {name!r}: a leaky-integrator readout with memory (τ = {_show(tau)}, dt = {dt:g}); the chip's "
                   "decoders read the last time step's spikes or their rate (an LI passes through only with τ = dt, "
                   "R = 1, v_leak = 0)")


def _spec(meta: Mapping[str, Any], ours: bool, layers: list[HiddenLayer], decoder: tuple[np.ndarray, np.ndarray],
          T: int) -> SpikingActorSpec:
    w, b = decoder
    if ours:
        act = _meta_int(meta, NirKey.ACT_DIM, None)
        rows = _meta_value(meta, NirKey.DECODER)
        if rows != DECODER_ROWS or act is None or w.shape[0] != 2 * act:
            raise NirError(f"the decoder has {w.shape[0]} rows; metadata {NirKey.DECODER.value} = {rows!r} and "
                           f"{NirKey.ACT_DIM.value} = {act!r} ask for {DECODER_ROWS!r} blocks of act_dim rows each")
        mean_w, mean_b, ls_w, ls_b = w[:act], b[:act], w[act:], b[act:]
    else:  # another stack's graph: its output is the mean; the log-std (unused on the device) is zero
        act = w.shape[0]
        mean_w, mean_b, ls_w, ls_b = w, b, np.zeros_like(w), np.zeros_like(b)
    obs_dim = layers[0].in_features
    tau = _meta_int(meta, NirKey.TAU, T)
    eps, m = _meta_float(meta, NirKey.EXIT_EPS), _meta_int(meta, NirKey.EXIT_M, None)
    if (eps is None) != (m is None):
        raise NirError(f"metadata {NirKey.EXIT_EPS.value} and {NirKey.EXIT_M.value} come together (the early exit's ε and m)")
    try:
        early_exit = None if eps is None else EarlyExit(eps=eps, m=m)
        extra = {}
        for k, v in meta.items():
            if str(k).startswith(META_PREFIX):
                v = _meta_value(meta, k)
                if not isinstance(v, str):
                    raise NirError(f"metadata {k} = {v!r} is not a string")
                extra[str(k)[len(META_PREFIX):]] = v
        return SpikingActorSpec(
            obs_dim=obs_dim, act_dim=act, hidden=tuple(layer.out_features for layer in layers),
            neuron=_meta_enum(meta, NirKey.NEURON, NeuronKind, NeuronKind.LEAKY), T=T, tau=tau, early_exit=early_exit,
            readout=_meta_enum(meta, NirKey.READOUT, Readout, Readout.LAST), layers=tuple(layers),
            mean_weight=mean_w.astype(np.float32), mean_bias=mean_b.astype(np.float32),
            log_std_weight=ls_w.astype(np.float32), log_std_bias=ls_b.astype(np.float32),
            action_scale=_meta_vector(meta, NirKey.ACTION_SCALE, act, 1.0),
            action_bias=_meta_vector(meta, NirKey.ACTION_BIAS, act, 0.0),
            obs_offset=_meta_vector(meta, NirKey.OBS_OFFSET, obs_dim, 0.0),
            obs_scale=_meta_vector(meta, NirKey.OBS_SCALE, obs_dim, 1.0), metadata=extra)
    except SpecError as exc:
        raise NirError(f"the graph's network is inconsistent: {exc}") from None
