"""Every numeric flag of every command is range-checked (``missions.cli.number``): a bad value
gives one line on stderr and exit status 2, before any work starts.

The bulk runs each package's real ``main`` in this process (same parser, same exit path as
``python -m ...``); one case per command also runs as a real subprocess.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from missions import builtin_mission

PLANT = str(builtin_mission("paper_plant"))

# command -> (module run with -m, the arguments that make the rest of the command line valid)
COMMANDS = {
    "serve": ("gcs_mec", ["serve", "--mission", PLANT]),
    "swarm": ("gcs_mec", ["--mission", PLANT]),
    "sweep": ("gcs_mec", ["sweep", "--mission", PLANT, "--out", "unused"]),
    "figures": ("gcs_mec", ["figures", "unused"]),
    "emulate": ("link_emulator", ["run", "--mission", PLANT]),
    "vehicle": ("uav_firmware_sim", ["--mission", PLANT, "--connect", "udpout:127.0.0.1:14600"]),
}

# (command, flag, bad values): NaN / inf for every float flag, out-of-range and non-numbers for all
CASES = [
    ("serve", "--altitude", ["nan", "-5", "0", "inf", "10001", "high"]),
    ("serve", "--seed", ["-1", "1.5", "nan"]),
    ("swarm", "--swarm", ["0", "1001", "-3", "nan"]),
    ("swarm", "--seed", ["-1"]),
    ("swarm", "--speedup", ["nan", "0", "-1", "inf", "1e5"]),
    ("swarm", "--max-iterations", ["0", "nan"]),
    ("swarm", "--tau", ["-1", "51"]),
    ("swarm", "--per", ["nan", "-0.1", "1.5", "inf"]),
    ("swarm", "--vehicles-per-host", ["0", "-1"]),
    ("sweep", "--sizes", ["10,nan", "1,20", "10,x"]),
    ("sweep", "--runs", ["0"]),
    ("sweep", "--taus", ["0,-1"]),
    ("sweep", "--seed", ["-2"]),
    ("sweep", "--workers", ["0"]),
    ("sweep", "--chunk", ["0"]),
    ("figures", "--snapshot-agents", ["0", "nan"]),
    ("figures", "--seed", ["-1"]),
    ("emulate", "--vehicles", ["0", "4001"]),
    ("emulate", "--sysid-base", ["0", "256"]),
    ("emulate", "--vehicle-port-base", ["-1", "70000"]),
    ("emulate", "--seed", ["-1"]),
    ("emulate", "--speedup", ["nan", "0", "inf"]),
    ("emulate", "--per", ["nan", "2"]),
    ("emulate", "--stats-period", ["nan", "-1"]),
    ("emulate", "--packet-batch-ms", ["inf", "0"]),
    ("emulate", "--release-spin-ms", ["nan", "-0.1"]),
    ("vehicle", "--count", ["0", "256"]),
    ("vehicle", "--sysid-base", ["0", "256"]),
    ("vehicle", "--connect-port-step", ["-1"]),
    ("vehicle", "--gcs-port-base", ["0", "65536"]),
    ("vehicle", "--speedup", ["nan", "0", "inf"]),
    ("vehicle", "--seed", ["-1"]),
    ("vehicle", "--tick-hz", ["nan", "-20"]),
    ("vehicle", "--truth-hz", ["inf", "0"]),
    ("vehicle", "--spawn-index-base", ["-1"]),
]
PARAMS = [(c, f, v) for c, f, values in CASES for v in values]


def _main(module: str):
    if module == "gcs_mec":
        from gcs_mec.__main__ import main
    elif module == "link_emulator":
        from link_emulator.__main__ import main
    else:
        from uav_firmware_sim.cli import main
    return main


@pytest.mark.parametrize("command,flag,value", PARAMS, ids=[f"{c} {f} {v}" for c, f, v in PARAMS])
def test_bad_number_one_line_exit_2(capsys, command, flag, value):
    module, base = COMMANDS[command]
    with pytest.raises(SystemExit) as exc:
        _main(module)([*base, f"{flag}={value}"])
    assert exc.value.code == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1, err
    assert flag in err and repr(value) in err and "Traceback" not in err


@pytest.mark.parametrize("command,flag,value", [("serve", "--altitude", "nan"),
                                                ("emulate", "--per", "nan"),
                                                ("vehicle", "--tick-hz", "nan")])
def test_bad_number_real_process(command, flag, value):
    module, base = COMMANDS[command]
    p = subprocess.run([sys.executable, "-m", module, *base, flag, value], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr.count("\n") == 1 and flag in p.stderr and "Traceback" not in p.stderr, p.stderr


def test_good_values_still_parse():
    from missions.cli import OneLineParser
    from gcs_mec.cli import serve

    parser = OneLineParser(prog="serve")
    serve.add_arguments(parser)
    args = parser.parse_args(["--mission", PLANT, "--altitude", "12.5", "--seed", "3"])
    assert args.altitude == 12.5 and args.seed == 3
    assert parser.parse_args(["--mission", PLANT]).altitude is None  # default: the mission's altitude
