"""Resilience and scale-out: kill -9 then --resume is bit-identical; two jax.distributed
processes share the samples and both end with the one-process result."""

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # the long tier: end-to-end (make test-long)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TESTS = os.path.dirname(os.path.abspath(__file__))

SCRIPT = textwrap.dedent("""
    import sys
    sys.path.insert(0, sys.argv[1])
    import jax
    if len(sys.argv) > 4:
        jax.distributed.initialize(coordinator_address=sys.argv[4], num_processes=2,
                                   process_id=int(sys.argv[5]))
    import numpy as np, toy, jaxsmc as js
    mc = js.monte_carlo(toy.scenario(t_final=float(sys.argv[3])), n=48, seed=5,
                        sampler=toy.unstable_sampler, chunk_size=4, out=sys.argv[2], resume=True,
                        progress=False)
    np.savez(sys.argv[2] + f"/final_{jax.process_index()}.npz", iae=mc.metrics["iae"],
             fail=mc.fail_step, m=mc.inputs["params.m"])
""")


def _env():
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    env["PYTHONPATH"] = ROOT
    return env


def _load(folder, proc=0):
    z = np.load(os.path.join(folder, f"final_{proc}.npz"))
    return {k: z[k] for k in z.files}


def test_kill_9_then_resume_is_bit_identical(tmp_path):
    script = tmp_path / "run.py"
    script.write_text(SCRIPT)
    ref, cut = tmp_path / "ref", tmp_path / "cut"
    subprocess.run(
        [sys.executable, str(script), TESTS, str(ref), "20.0"], check=True, env=_env(), timeout=600
    )
    proc = subprocess.Popen([sys.executable, str(script), TESTS, str(cut), "20.0"], env=_env())
    chunks = cut / "chunks"
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if chunks.exists() and len(list(chunks.glob("chunk_*.npz"))) >= 3:
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the run finished before it could be killed; make it longer"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = len(list(chunks.glob("chunk_*.npz")))
    assert 3 <= done < 12
    subprocess.run(
        [sys.executable, str(script), TESTS, str(cut), "20.0"], check=True, env=_env(), timeout=600
    )
    a, b = _load(ref), _load(cut)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert (a["fail"] >= 0).any()  # the unstable samples are in the result, flagged


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_with_jax_distributed_match_one(tmp_path):
    script = tmp_path / "run.py"
    script.write_text(SCRIPT)
    one, two = tmp_path / "one", tmp_path / "two"
    subprocess.run(
        [sys.executable, str(script), TESTS, str(one), "1.0"], check=True, env=_env(), timeout=600
    )
    addr = f"127.0.0.1:{_free_port()}"
    procs = [
        subprocess.Popen(
            [sys.executable, str(script), TESTS, str(two), "1.0", addr, str(p)],
            env=_env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        for p in (0, 1)
    ]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err.decode()[-2000:]
    ref = _load(one)
    for proc in (0, 1):
        got = _load(two, proc)
        for k in ref:
            np.testing.assert_array_equal(ref[k], got[k])
    assert (two / "result.npz").exists()
