"""use_cpu_cores: one host device per core, set before JAX starts, refused clearly after."""

import os
import subprocess
import sys

import pytest

from jaxsmc.cpu import use_cpu_cores

_SCRIPT = """
import jax, jaxsmc as js
print(js.use_cpu_cores({n}), len(jax.devices("cpu")))
jax.numpy.zeros(1).block_until_ready()
print(js.use_cpu_cores({n}))  # the count in effect: fine
try:
    js.use_cpu_cores({other})
except RuntimeError as err:
    print("refused:", err)
"""


def _run(code, **env):
    base = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    r = subprocess.run(
        [sys.executable, "-c", code],
        env={**base, **env},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    return r.stdout.splitlines()


def test_sets_device_count_before_start_and_refuses_a_change_after():
    out = _run(_SCRIPT.format(n=3, other=2))
    assert out[0] == "3 3"
    assert out[1] == "3"
    assert out[2].startswith("refused: use_cpu_cores(2): JAX already runs with 3 CPU device(s)")


@pytest.mark.slow
def test_default_respects_the_environment_then_the_cores():
    code = "import jax, jaxsmc as js; js.use_cpu_cores(); print(len(jax.devices('cpu')))"
    assert _run(code, JAX_NUM_CPU_DEVICES="3") == ["3"]
    assert _run(code, XLA_FLAGS="--xla_force_host_platform_device_count=5") == ["5"]
    assert _run(code) == [str(len(os.sched_getaffinity(0)))]


@pytest.mark.parametrize("bad", [0, -2, 1.5, "2", True])
def test_bad_count_names_the_value(bad):
    with pytest.raises(ValueError, match=r"n must be a positive integer, got " + repr(bad)):
        use_cpu_cores(bad)
