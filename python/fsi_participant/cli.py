"""The command line of a participant process: arguments, scene, connection, exit status.

    sys.exit(fsi_participant.run(Role.STRUCTURE, MyBeam, name="my-beam"))

`make_solver(scene, args)` builds the solver from the resolved scene (a dict read from the
TOML file that scripts/run writes, every default filled in) and the parsed arguments; an
exception there is reported to the peers as a SolverError so that the whole run stops at
once. Exit status: 0 after Finish, 1 on any failure, 2 on a usage error.
"""

import argparse
import logging
import os
import sys
import tomllib
from pathlib import Path

import iceoryx2 as iox2

from .participant import HandshakeRefused, drive_fluid, drive_structure
from .transport import Endpoint, Failure, PeerAborted, install_signal_handlers
from .wire import Role, Status


def load_scene(path):
    with open(path, "rb") as f:
        return tomllib.load(f)


def output_directory(scene, given):
    """`--out`/FSI_OUT, else the scene's output.directory, else out/<scene name>; created."""
    out = Path(given or scene.get("output", {}).get("directory")
               or Path("out") / scene.get("scene", {}).get("name", "run"))
    out.mkdir(parents=True, exist_ok=True)
    return out


def logger(name):
    log = logging.getLogger(name)
    if not log.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter(f"[{name}] %(message)s"))
        log.addHandler(handler)
        log.setLevel(logging.INFO)
        log.propagate = False
    return log


def run(role, make_solver, *, name, description=None, argv=None, add_arguments=None,
        offline=None):
    """Runs one participant process; returns its exit status.

    `add_arguments(parser)` adds the solver's own options; `offline(solver, args)` may answer
    a command that needs no run (e.g. print a static solution) by returning an exit status,
    or return None to go on with the coupled run.
    """
    role = Role(role)
    log = logger(name)
    parser = argparse.ArgumentParser(prog=name, description=description)
    parser.add_argument("--scene", default=os.environ.get("FSI_SCENE"),
                        help="the resolved scene file (default: $FSI_SCENE)")
    parser.add_argument("--run-id", default=os.environ.get("FSI_RUN_ID"),
                        help="run id shared by the three processes (default: $FSI_RUN_ID)")
    parser.add_argument("--out", default=os.environ.get("FSI_OUT"),
                        help="output directory (default: $FSI_OUT)")
    if add_arguments:
        add_arguments(parser)
    args = parser.parse_args(argv)
    if not args.scene:
        log.error("error: no scene (give --scene FILE or set FSI_SCENE)")
        return 2
    iox2.set_log_level(iox2.LogLevel.Error)
    install_signal_handlers()

    scene, solver, setup_error = {}, None, None
    try:
        scene = load_scene(args.scene)
        args.out = output_directory(scene, args.out)
        solver = make_solver(scene, args)
    except (OSError, KeyError, ValueError, TypeError, IndexError, tomllib.TOMLDecodeError) as e:
        setup_error = f"{role.label} model: {type(e).__name__}: {e} (scene {args.scene})"
    if setup_error is None and offline is not None:
        code = offline(solver, args)
        if code is not None:
            return code
    if not args.run_id:
        log.error(f"error: {setup_error}" if setup_error else
                  "error: a coupled run needs --run-id ID (or FSI_RUN_ID)")
        return 1 if setup_error else 2
    timeouts = scene.get("coupling", {}).get("timeouts", {})
    startup = float(timeouts.get("startup", 60.0))
    reply = float(timeouts.get("reply", 600.0))

    try:
        endpoint = Endpoint(role, args.run_id, startup, reply)
    except (Failure, PeerAborted) as e:
        log.error(f"error: {e}")
        return 1
    except Exception as e:
        log.error(f"error: cannot set up the iceoryx2 transport: {e!r}")
        return 1
    try:
        if setup_error:
            raise Failure(Status.SOLVER_ERROR, setup_error)
        if role == Role.STRUCTURE:
            stats = drive_structure(endpoint, solver)
        else:
            stats = drive_fluid(endpoint, solver, startup)
        log.info(f"coupled run complete: {stats.steps} steps, {stats.iterations} iterations, "
                 f"{stats.compute_seconds:.3f} s computing")
        return 0
    except (PeerAborted, HandshakeRefused) as e:
        log.error(f"error: {e}")
    except Failure as e:
        log.error(f"error: {e}")
        endpoint.abort(e.status, str(e))
    except Exception as e:
        text = f"{role.label} participant failed: {type(e).__name__}: {e}"
        log.error(f"error: {text}")
        endpoint.abort(Status.SOLVER_ERROR, text)
    finally:
        endpoint.close()
    return 1
