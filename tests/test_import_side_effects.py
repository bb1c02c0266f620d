"""``import epcontrol`` (a script, a notebook) installs no signal handler and reads no command
line; the ``epcontrol`` command holds its signals only while its own modules import."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

HANDLERS = ("import signal; print(signal.getsignal(signal.SIGINT) is signal.default_int_handler, "
            "signal.getsignal(signal.SIGTERM) is signal.SIG_DFL, signal.getsignal(signal.SIGHUP) is signal.SIG_DFL)")


def _python(code: str) -> str:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


@pytest.mark.parametrize("argv0", ["script.py", "epcontrol"])
def test_import_epcontrol_leaves_the_signal_handlers_at_the_defaults(argv0):
    """Whatever ``sys.argv`` says (a script named ``epcontrol`` too), the handlers stay Python's."""
    assert _python(f"import sys; sys.argv = [{argv0!r}, 'run']; import epcontrol; {HANDLERS}") == "True True True"


def test_importing_the_command_line_module_restores_the_handlers():
    assert _python(f"import epcontrol.cli; {HANDLERS}") == "True True True"


def test_import_epcontrol_loads_no_gymnasium_and_registers_the_envs_when_it_loads():
    out = _python("import sys, importlib.util, epcontrol; print('gymnasium' in sys.modules, 'numpy' in sys.modules); "
                  "importlib.util.find_spec('gymnasium'); "  # a look-up alone neither loads nor unhooks
                  "import gymnasium; print(all(i in gymnasium.registry for i in epcontrol.envs.ENV_IDS))")
    assert out.splitlines() == ["False False", "True"]
    # gymnasium imported first: registered at once
    assert _python("import gymnasium, epcontrol, epcontrol.envs as e; "
                   "print(all(i in gymnasium.registry for i in e.ENV_IDS))") == "True"
