"""The hybrid's per-tick model call as Python floats (issue 13): terms_pair_floats and
terms_pair_flat (the two state sets as one array, joint by joint) give terms_pair's values
exactly, and runs the session through the same binding as its Python
wrapper would (the wrapper's per-run checks left out only where they cannot apply)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort

from revnm.machine import load_machine
from revnm_daemon.model import RevnmModel, _runner, load_model


def shipped_model() -> RevnmModel:
    """The shipped default model of the shipped machine."""
    machine = load_machine()
    return load_model(
        Path(__file__).parents[2] / f"daemon/revnm_daemon/models/{machine.name}.onnx", machine
    )


def random_state_sets(
    model: RevnmModel, rng: np.random.Generator
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Two state sets h (one array per joint, joint order) drawn across the model's
    normalisation range and 5 % beyond it on either side."""
    norm = model.meta["normalisation"]

    def one() -> list[np.ndarray]:
        out = []
        for j in model.joints:
            lo, hi = np.asarray(norm[f"{j}.h"]["min"]), np.asarray(norm[f"{j}.h"]["max"])
            out.append(lo + rng.uniform(-0.05, 1.05, len(lo)) * (hi - lo))
        return out

    return one(), one()


def test_terms_pair_floats_are_terms_pairs_values() -> None:
    model = shipped_model()
    rng = np.random.default_rng(11)
    for _ in range(50):
        h_a, h_b = random_state_sets(model, rng)
        (t_a, t_b), (s_a, s_b) = model.terms_pair_floats(h_a, h_b)
        flat = np.concatenate([np.concatenate((a, b)) for a, b in zip(h_a, h_b, strict=True)])
        assert model.terms_pair_flat(flat) == ([t_a, t_b], [s_a, s_b])
        t_pair, s_pair = (x.copy() for x in model.terms_pair(h_a, h_b))
        assert all(type(x) is float for rows in (t_a, t_b) for row in rows for x in row)
        assert np.array_equal(np.array([t_a, t_b]), t_pair)
        assert np.array_equal(np.array([s_a, s_b]), s_pair)
        assert len(t_a) == len(s_a) == len(model.joints)


def test_the_runner_calls_the_cpu_session_directly_and_runs_what_the_wrapper_runs() -> None:
    model = shipped_model()
    session, binding = model.terms_session, model._pair
    run = _runner(session, binding)
    assert run.func == session._sess.run_with_iobinding  # the C++ session: no wrapper
    for buffer in model._pair_h:
        buffer[:] = np.linspace(0.1, 0.9, buffer.size, dtype=np.float32).reshape(buffer.shape)
    session.run_with_iobinding(binding)
    expected = model._pair_t_buffer.copy(), model._pair_s_buffer.copy()
    model._pair_t_buffer[:] = np.nan
    model._pair_s_buffer[:] = np.nan
    run()
    assert np.array_equal(model._pair_t_buffer, expected[0])
    assert np.array_equal(model._pair_s_buffer, expected[1])


def test_the_runner_keeps_the_wrapper_for_a_binding_of_another_session() -> None:
    model = shipped_model()
    other = ort.InferenceSession(str(model.path), providers=["CPUExecutionProvider"])
    run = _runner(other, model._pair)  # (the wrapper refuses it on run: it is not direct)
    assert run.func == other.run_with_iobinding
