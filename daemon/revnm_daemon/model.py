"""The daemon's RevNM model: an ONNX file from ``tools/export_onnx.py`` run by onnxruntime
(never torch). Graph layout and metadata keys: :mod:`revnm_tools.export`.

* :func:`load_model` reads, validates against the machine description, builds a
  single-threaded session tuned for one sample per call, a second one of the graph cut down
  to T and S (what the hybrid's tick asks for; the full graph would run the inverse and
  forward branches too: :mod:`revnm_daemon.graph_cut`, checked bit for bit against the full
  graph at load), and warms them up. It refuses a file
  that is unreadable, not ONNX, lacks a metadata key, is for another machine (digest), has
  other joints or another format version, with a :class:`ModelError` naming file and reason.
* :class:`RevnmModel` evaluates one sample in physical units: float64 numpy in and out, float32
  inside (the graph's type; relative rounding ~6e-8, far below sensor noise). Real-time path:
  :meth:`RevnmModel.inverse`, :meth:`RevnmModel.inverse_all`, :meth:`RevnmModel.forward` and
  :meth:`RevnmModel.terms_all` (what the hybrid controller calls each tick) copy
  into preallocated input buffers and run the session; only the tiny output arrays of
  onnxruntime are allocated.
* :class:`ModelSlot` holds the model in use and swaps in a new one only if it loads and
  validates (deploy while running); loading is *not* real-time safe (run it off the tick,
  e.g. in a thread: swapping the reference is atomic).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

from revnm.machine import MachineDescription
from revnm.model_format import META_PREFIX, MODEL_FORMAT_VERSION, REQUIRED_METADATA
from revnm_daemon.graph_cut import cut_model

WARMUP_RUNS = 50


class ModelError(ValueError):
    """A model file the daemon will not use: ``path`` and ``reason``."""

    def __init__(self, path: str | Path, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path = str(path)
        self.reason = reason


def session_options() -> ort.SessionOptions:
    """Single-sample latency: one thread, sequential, all graph optimisations, no spinning."""
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.enable_mem_pattern = True
    opts.log_severity_level = 3
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return opts


@dataclass(frozen=True)
class _Joint:
    h: np.ndarray  # (1, F) input buffer, float32 (the graph's type)
    dx: np.ndarray  # (1, 3)
    xu: np.ndarray  # (1, 3)
    inverse: np.ndarray  # (1, 3) output buffers: eq 15 (x2, x3, u)
    t: np.ndarray  # (1, 3)
    s: np.ndarray  # (1, 1)
    forward: np.ndarray  # (1, 3)


class RevnmModel:
    """A validated, warmed-up model of one machine. Not thread-safe per instance: call it from
    the tick only.

    The session runs through IO bindings on preallocated buffers: inputs are copied into
    float32 arrays the session reads in place, and it writes its outputs into float32
    arrays, so a call allocates nothing but the returned tuple (and the T view). Every graph
    input is bound on every run (onnxruntime requires it); the buffers of the joints not asked
    for keep their last values and cost only their compute.
    """

    def __init__(
        self,
        path: Path,
        session: ort.InferenceSession,
        meta: dict[str, Any],
        terms_session: ort.InferenceSession | None = None,
    ) -> None:
        self.path = path
        self.session = session
        # T and S (terms_all, terms_pair: the hybrid's tick) from the graph cut down to them
        # when there is one (_terms_session): the full graph computes the inverse and the
        # forward outputs on every run too, bound or not
        self.terms_session = terms_session if terms_session is not None else session
        self.meta = meta
        self.file_sha256 = ""  #: of the file's bytes (set by load_model): tells deploys apart
        self.joints: tuple[str, ...] = tuple(meta["joints"])
        self.features = {j: len(meta["inputs"][j]) for j in self.joints}
        self._j: dict[str, _Joint] = {
            j: _Joint(
                h=np.zeros((1, self.features[j]), np.float32),
                dx=np.zeros((1, 3), np.float32),
                xu=np.zeros((1, 3), np.float32),
                inverse=np.zeros((1, 3), np.float32),
                t=np.zeros((1, 3), np.float32),
                s=np.zeros((1, 1), np.float32),
                forward=np.zeros((1, 3), np.float32),
            )
            for j in self.joints
        }
        self._values: list[ort.OrtValue] = []  # keep the OrtValues (and their arrays) alive
        self._inverse = {j: self._binding(self._inverse_outputs(j)) for j in self.joints}
        self._inverse_all = self._binding(
            [o for j in self.joints for o in self._inverse_outputs(j)]
        )
        self._forward = {
            j: self._binding([(f"{j}.forward", self._j[j].forward)]) for j in self.joints
        }
        self._terms = self._binding(
            [o for j in self.joints for o in self._inverse_outputs(j)[1:]], self.terms_session
        )
        self._t_all = np.zeros((len(self.joints), 3))
        self._s_all = np.zeros(len(self.joints))
        # two state sets in one run (batch 2): the hybrid's measured and reference histories
        n = len(self.joints)
        # joint i's two rows of h, (2, F_i), are a block of one flat buffer, block after block
        # (terms_pair_flat: one cast-copy fills every input)
        self._pair_flat = np.zeros(2 * sum(self.features.values()), np.float32)
        ends = np.cumsum([2 * self.features[j] for j in self.joints]).tolist()
        self._pair_h = [
            self._pair_flat[a:b].reshape(2, self.features[j])
            for a, b, j in zip([0, *ends[:-1]], ends, self.joints, strict=True)
        ]
        # the outputs of every joint in one buffer each, (J, 2, ...): joint i's rows are the
        # contiguous block the session writes, and one cast-copy per call reorders them
        self._pair_t_buffer = np.zeros((n, 2, 3), np.float32)
        self._pair_s_buffer = np.zeros((n, 2, 1), np.float32)
        self._pair_t = list(self._pair_t_buffer)
        self._pair_s = list(self._pair_s_buffer)
        self._pair = self.terms_session.io_binding()
        pair_inputs = {i.name for i in self.terms_session.get_inputs()}
        for i, j in enumerate(self.joints):
            self._pair.bind_ortvalue_input(f"{j}.h", self._value(self._pair_h[i]))
            for name in (f"{j}.dx", f"{j}.xu"):  # (the full graph needs every input bound)
                if name in pair_inputs:
                    self._pair.bind_ortvalue_input(name, self._value(np.zeros((2, 3), np.float32)))
            self._pair.bind_ortvalue_output(f"{j}.T", self._value(self._pair_t[i]))
            self._pair.bind_ortvalue_output(f"{j}.S", self._value(self._pair_s[i]))
        self._pair_t_all = np.zeros((2, n, 3))
        self._pair_s_all = np.zeros((2, n))
        self._run_pair = _runner(self.terms_session, self._pair)
        # the outputs' rows in the order terms_pair returns them, (2, J, 3) and (2, J): views
        self._pair_t_rows = self._pair_t_buffer.transpose(1, 0, 2)
        self._pair_s_rows = self._pair_s_buffer[:, :, 0].T

    def _inverse_outputs(self, j: str) -> list[tuple[str, np.ndarray]]:
        jt = self._j[j]
        return [(f"{j}.inverse", jt.inverse), (f"{j}.T", jt.t), (f"{j}.S", jt.s)]

    def _value(self, array: np.ndarray) -> ort.OrtValue:
        value = ort.OrtValue.ortvalue_from_numpy(array)  # shares the array's memory
        self._values.append(value)
        return value

    def _binding(
        self, outputs: list[tuple[str, np.ndarray]], session: ort.InferenceSession | None = None
    ) -> ort.IOBinding:
        session = self.session if session is None else session
        binding = session.io_binding()
        inputs = {i.name for i in session.get_inputs()}
        for j, jt in self._j.items():
            for name, array in ((f"{j}.h", jt.h), (f"{j}.dx", jt.dx), (f"{j}.xu", jt.xu)):
                if name in inputs:
                    binding.bind_ortvalue_input(name, self._value(array))
        for name, array in outputs:
            binding.bind_ortvalue_output(name, self._value(array))
        return binding

    @property
    def training_hash(self) -> str:
        return str(self.meta["training_hash"])

    @property
    def form(self) -> str:
        """``continuous`` (dx are time derivatives) or ``discrete`` (one-period differences)."""
        return str(self.meta["training"].get("form"))

    def inverse(self, joint: str, h: np.ndarray, dx: np.ndarray) -> tuple[float, np.ndarray, float]:
        """Real-time path. Eq 15 for one sample: (u, (T1, T2, T3), S) for state set ``h``
        (F,) and desired derivatives ``dx`` (3,), physical units; T (a float64 copy, (3,))
        and S in the model's normalised units."""
        jt = self._j[joint]
        jt.h[0] = h
        jt.dx[0] = dx
        self.session.run_with_iobinding(self._inverse[joint])
        return float(jt.inverse[0, 2]), jt.t[0].astype(np.float64), float(jt.s[0, 0])

    def inverse_all(
        self, h: dict[str, np.ndarray] | tuple[np.ndarray, ...], dx: Any
    ) -> list[tuple[float, np.ndarray, float]]:
        """Real-time path. :meth:`inverse` of every joint in one session run (the per-tick
        call of the controller); ``h`` and ``dx`` indexed by joint name or in joint order."""
        for i, (j, jt) in enumerate(self._j.items()):
            jt.h[0] = h[j] if isinstance(h, dict) else h[i]
            jt.dx[0] = dx[j] if isinstance(dx, dict) else dx[i]
        self.session.run_with_iobinding(self._inverse_all)
        return [
            (float(jt.inverse[0, 2]), jt.t[0].astype(np.float64), float(jt.s[0, 0]))
            for jt in self._j.values()
        ]

    def terms_all(self, h: Any) -> tuple[np.ndarray, np.ndarray]:
        """Real-time path. T (J, 3) and S (J,) of every joint, normalised units, for ``h``
        indexed by joint name or in joint order (the hybrid controller's per-tick call,
        :class:`revnm.control.hybrid.RevnmTerms`). The arrays are reused by the next call."""
        for i, (j, jt) in enumerate(self._j.items()):
            jt.h[0] = h[j] if isinstance(h, dict) else h[i]
        self.terms_session.run_with_iobinding(self._terms)
        for i, jt in enumerate(self._j.values()):
            self._t_all[i] = jt.t[0]
            self._s_all[i] = jt.s[0, 0]
        return self._t_all, self._s_all

    def terms_pair(self, h_a: Any, h_b: Any) -> tuple[np.ndarray, np.ndarray]:
        """Real-time path. :meth:`terms_all` of two state sets in one session run (batch 2;
        each row as the single-sample run gives it): T (2, J, 3) and S (2, J), ``h_a``,
        ``h_b`` in joint order. The arrays are reused by the next call."""
        self._pair_run(h_a, h_b)
        np.copyto(self._pair_t_all, self._pair_t_rows)
        np.copyto(self._pair_s_all, self._pair_s_rows)
        return self._pair_t_all, self._pair_s_all

    def terms_pair_floats(
        self, h_a: Any, h_b: Any
    ) -> tuple[list[list[list[float]]], list[list[float]]]:
        """Real-time path. :meth:`terms_pair` as Python floats: T [[row of 3] per joint] and
        S [value per joint] of ``h_a`` and of ``h_b`` (``(T_a, T_b), (S_a, S_b)``; float32
        to float is exact, so the same values), without the float64 copies."""
        self._pair_run(h_a, h_b)
        return self._pair_t_rows.tolist(), self._pair_s_rows.tolist()

    def terms_pair_flat(self, h: np.ndarray) -> tuple[list[list[list[float]]], list[list[float]]]:
        """Real-time path. :meth:`terms_pair_floats` of the two state sets given as one array
        (float64), joint by joint: joint 0's h_a then its h_b, joint 1's h_a then its h_b,
        ... (2 F_j values per joint, the hybrid's gather order)."""
        np.copyto(self._pair_flat, h)  # (the cast to the graph's float32, as the row copies)
        self._run_pair()
        return self._pair_t_rows.tolist(), self._pair_s_rows.tolist()

    def _pair_run(self, h_a: Any, h_b: Any) -> None:
        for i, buffer in enumerate(self._pair_h):
            buffer[0] = h_a[i]
            buffer[1] = h_b[i]
        self._run_pair()

    def forward(self, joint: str, h: np.ndarray, x2: float, x3: float, u: float) -> np.ndarray:
        """Real-time path. Eq 14 for one sample: the predicted (dx1, dx2, dx3), physical
        (a float64 copy, (3,))."""
        jt = self._j[joint]
        jt.h[0] = h
        jt.xu[0, 0] = x2
        jt.xu[0, 1] = x3
        jt.xu[0, 2] = u
        self.session.run_with_iobinding(self._forward[joint])
        return jt.forward[0].astype(np.float64)

    def warm_up(self, runs: int = WARMUP_RUNS) -> None:
        """Run the graph a few times (first runs allocate and page in); not real-time."""
        for _ in range(runs):
            self.session.run_with_iobinding(self._inverse_all)
            for binding in (*self._inverse.values(), *self._forward.values()):
                self.session.run_with_iobinding(binding)
            for binding in (self._terms, self._pair):
                self.terms_session.run_with_iobinding(binding)

    @property
    def terms_graph(self) -> str:
        """Which graph gives T and S: ``cut`` (:func:`_terms_session`) or ``full``."""
        return "full" if self.terms_session is self.session else "cut"


def _runner(session: ort.InferenceSession, binding: ort.IOBinding) -> Callable[[], None]:
    """``session.run_with_iobinding(binding)`` as a call without arguments. The Python
    wrapper of onnxruntime checks the binding's session and WebGPU graph capture on every run
    (a few us of the tick); with no capture (a CPU session: checked here, once) it only
    forwards to the C++ session, so that one is called directly, the same run."""
    inner = getattr(session, "_sess", None)
    raw = getattr(binding, "_iobinding", None)
    capture = getattr(inner, "is_webgpu_graph_capture_enabled", None)
    if (
        inner is not None
        and raw is not None
        and getattr(binding, "_session", None) is inner
        and (capture is None or not capture())
    ):
        return functools.partial(inner.run_with_iobinding, raw, None)
    return functools.partial(session.run_with_iobinding, binding)


def read_metadata(path: Path, session: ort.InferenceSession) -> dict[str, Any]:
    props = session.get_modelmeta().custom_metadata_map
    meta: dict[str, Any] = {}
    for key in REQUIRED_METADATA:
        full = META_PREFIX + key
        if full not in props:
            raise ModelError(path, f"missing metadata key {full!r}")
    for full, text in props.items():
        if full.startswith(META_PREFIX):
            try:
                meta[full[len(META_PREFIX) :]] = json.loads(text)
            except json.JSONDecodeError as exc:
                raise ModelError(path, f"metadata {full!r} is not JSON: {exc}") from None
    return meta


def validate(path: Path, meta: dict[str, Any], machine: MachineDescription) -> None:
    """Raise :class:`ModelError` when ``meta`` does not fit ``machine`` or this daemon."""
    if meta["format_version"] != MODEL_FORMAT_VERSION:
        raise ModelError(
            path,
            f"model format version {meta['format_version']!r}, this daemon reads "
            f"{MODEL_FORMAT_VERSION}",
        )
    if meta["machine_digest"] != machine.digest:
        raise ModelError(
            path,
            f"model is for machine {meta['machine']!r} with description digest "
            f"{str(meta['machine_digest'])[:12]}..., this machine {machine.name!r} has "
            f"{machine.digest[:12]}... (retrain or re-export for this description)",
        )
    if tuple(meta["joints"]) != tuple(machine.joint_names):
        raise ModelError(
            path, f"model joints {meta['joints']} != machine joints {list(machine.joint_names)}"
        )
    for j in machine.joint_names:
        if j not in meta["inputs"]:
            raise ModelError(path, f"metadata 'revnm.inputs' has no entry for joint {j!r}")


def _check_graph(path: Path, session: ort.InferenceSession, meta: dict[str, Any]) -> None:
    inputs = {i.name: i.shape for i in session.get_inputs()}
    outputs = {o.name for o in session.get_outputs()}
    for j in meta["joints"]:
        f = len(meta["inputs"][j])
        want = {f"{j}.h": f, f"{j}.dx": 3, f"{j}.xu": 3}
        for name, width in want.items():
            if name not in inputs:
                raise ModelError(path, f"graph has no input {name!r}")
            if inputs[name][-1] != width:
                raise ModelError(path, f"graph input {name!r} has shape {inputs[name]}")
        for name in (f"{j}.inverse", f"{j}.T", f"{j}.S", f"{j}.forward"):
            if name not in outputs:
                raise ModelError(path, f"graph has no output {name!r}")


def load_model(path: str | Path, machine: MachineDescription) -> RevnmModel:
    """Load, validate against ``machine``, warm up. Not real-time safe.

    Raises :class:`ModelError` (file and reason) for an unreadable file, a file that is not
    a valid ONNX model, missing metadata, another machine digest, other joints, another
    format version, or a graph without the documented inputs and outputs.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ModelError(path, f"unreadable: {exc.strerror or exc}") from None
    try:
        session = ort.InferenceSession(
            data, sess_options=session_options(), providers=["CPUExecutionProvider"]
        )
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ModelError(path, f"not a valid ONNX model: {first[:200]}") from None
    meta = read_metadata(path, session)
    validate(path, meta, machine)
    _check_graph(path, session, meta)
    model = RevnmModel(path, session, meta, _terms_session(data, meta))
    try:
        model.warm_up()
    except Exception as exc:
        raise ModelError(path, f"warm-up run failed: {exc}") from None
    _check_finite(path, model)
    if model.terms_graph == "cut" and not _cut_agrees(model):
        model = RevnmModel(path, session, meta)  # the full graph's T and S, then
        model.warm_up()
    model.file_sha256 = hashlib.sha256(data).hexdigest()
    return model


def _cut_agrees(model: RevnmModel, samples: int = 64, seed: int = 0) -> bool:
    """Whether the cut graph's T and S are the full graph's, bit for bit, on random state
    sets over the trained range widened by half (single and paired runs). Not real-time."""
    rng = np.random.default_rng(seed)
    norm = model.meta["normalisation"]
    lo = [np.asarray(norm[f"{j}.h"]["min"], float) for j in model.joints]
    hi = [np.asarray(norm[f"{j}.h"]["max"], float) for j in model.joints]
    dx = [np.zeros(3) for _ in model.joints]
    for _ in range(samples):
        pair = [[a + rng.uniform(-0.5, 1.5, a.shape) * (b - a) for a, b in zip(lo, hi, strict=True)]
                for _ in range(2)]  # fmt: skip
        t_pair, s_pair = (x.copy() for x in model.terms_pair(*pair))
        for k, h in enumerate(pair):
            full = model.inverse_all(h, dx)  # (u, T, S) per joint, from the full graph
            t_full = np.array([t for _, t, _ in full])
            s_full = np.array([s for _, _, s in full])
            same = np.array_equal(t_full, t_pair[k], equal_nan=True)
            if not (same and np.array_equal(s_full, s_pair[k], equal_nan=True)):
                return False
    return True


def _terms_session(data: bytes, meta: dict[str, Any]) -> ort.InferenceSession | None:
    """A session of the graph cut down to the T and S outputs (:func:`cut_model`: what the
    hybrid's tick runs, eq 14's terms; 18 of the shipped model's 34 nodes, a third less time
    per run with the same kernels), or None when it is not cut (then the full graph gives
    them). load_model keeps it only if its outputs are the full graph's, bit for bit."""
    joints = meta["joints"]
    try:
        cut = cut_model(data, [f"{j}.{k}" for j in joints for k in ("T", "S")])
        options, providers = session_options(), ["CPUExecutionProvider"]
        return ort.InferenceSession(cut, options, providers=providers)
    except Exception:  # whatever stops the cut (CutError, onnxruntime's refusal): full graph
        return None


def _check_finite(path: Path, model: RevnmModel) -> None:
    """Refuse a model whose outputs are not finite at the middle of its trained range (a
    broken export or training run; a model that fails only somewhere is the controller's
    business: PD alone in those ticks)."""
    norm = model.meta["normalisation"]
    try:
        h = [np.add(norm[f"{j}.h"]["min"], norm[f"{j}.h"]["max"]) / 2 for j in model.joints]
        dx = [np.add(norm[f"{j}.dx"]["min"], norm[f"{j}.dx"]["max"]) / 2 for j in model.joints]
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelError(path, f"metadata normalisation malformed: {exc!r}") from None
    outputs = [np.hstack(out) for out in model.inverse_all(h, dx)]  # u, T (3), S per joint
    if not np.isfinite(outputs).all():
        raise ModelError(path, "outputs are not finite at the middle of the trained range")


class ModelSlot:
    """The model in use, swapped only for one that loads and validates.

    ``slot.model`` is read by the tick (a plain attribute read); :meth:`load` and
    :meth:`refresh` run off the tick. A failed load keeps the previous model and records the
    error in ``last_error``. A loaded model waits in ``candidate`` until the shell has
    handed it to the controller and calls :meth:`commit` (a controller that refuses it
    keeps the previous one, and so does the slot).
    """

    def __init__(self, machine: MachineDescription, model: RevnmModel | None = None) -> None:
        self.machine = machine
        self.model = model
        self.candidate: RevnmModel | None = None
        self.last_error: ModelError | None = None
        self._lock = threading.Lock()
        # the file of the model handed in is the one in use: without its stamp the first
        # refresh reloaded it and the controller restarted its history mid-motion (the
        # reliability campaign's 28-32 cm transients, 2 s after every start)
        self._stamp: tuple[int, int, int] | None = None if model is None else _stamp(model.path)

    def load(self, path: str | Path) -> bool:
        """Load ``path`` into ``candidate``; True if it loaded, False (previous model kept)
        otherwise."""
        with self._lock:
            stamp = _stamp(Path(path))
            try:
                model = load_model(path, self.machine)
            except ModelError as exc:
                self.last_error = exc
                self._stamp = stamp  # don't retry the same broken file on every refresh
                return False
            self.candidate = model
            self.last_error = None
            self._stamp = stamp
            return True

    def commit(self) -> None:
        """The candidate is in use now (the controller took it)."""
        if self.candidate is not None:
            self.model, self.candidate = self.candidate, None

    def discard(self) -> None:
        """The controller refused the candidate: forget it (the previous model stays)."""
        self.candidate = None

    def refresh(self, path: str | Path) -> bool:
        """Load ``path`` if it changed since the last attempt (inode, size, mtime; an
        atomic deploy replaces the inode). True when a new candidate loaded."""
        if _stamp(Path(path)) == self._stamp:
            return False
        return self.load(path)


def _stamp(path: Path) -> tuple[int, int, int] | None:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_ino, st.st_size, st.st_mtime_ns)


def benchmark(model: RevnmModel, calls: int = 5000, warmup: int = 500, seed: int = 0) -> dict:
    """Latency of single-sample calls, us: ``tick`` (:meth:`RevnmModel.inverse_all`, every
    joint in one run: the per-tick cost), ``inverse.<joint>`` and ``forward.<joint>``;
    median, p99 and max over ``calls`` calls after ``warmup``. Random inputs near the
    normalisation ranges of the metadata. Not real-time safe (it is the measurement)."""
    rng = np.random.default_rng(seed)
    norm = model.meta["normalisation"]

    def sample(name: str) -> np.ndarray:
        lo, hi = np.asarray(norm[name]["min"]), np.asarray(norm[name]["max"])
        return lo + rng.uniform(0.0, 1.0, lo.shape) * (hi - lo)

    h = {j: sample(f"{j}.h") for j in model.joints}
    dx = {j: sample(f"{j}.dx") for j in model.joints}
    cases: dict[str, Any] = {
        "tick": lambda: model.inverse_all(h, dx),
        "terms_all": lambda: model.terms_all(h),  # the hybrid controller's per-tick call
    }
    for j in model.joints:
        cases[f"inverse.{j}"] = lambda j=j: model.inverse(j, h[j], dx[j])
        cases[f"forward.{j}"] = lambda j=j: model.forward(j, h[j], 0.0, 0.0, 0.0)
    out: dict[str, dict[str, float]] = {}
    for name, call in cases.items():
        for _ in range(warmup):
            call()
        times = np.empty(calls)
        clock = time.perf_counter_ns
        for i in range(calls):
            t0 = clock()
            call()
            times[i] = clock() - t0
        times /= 1e3
        out[name] = {
            "median_us": round(float(np.median(times)), 2),
            "p99_us": round(float(np.percentile(times, 99)), 2),
            "max_us": round(float(times.max()), 2),
        }
    return out
