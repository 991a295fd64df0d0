"""`aerialvla-data torchrun`: torchrun itself (its option parser and its launcher, so each of its
options works: --nproc-per-node, --nnodes, the rendezvous options), each rank running
`python -m aerialvla.cli train ...`, and a failed job reported in one line.

Plain torchrun reports a failed rank with a traceback and a framed table. Here the failure that
explains the others becomes one line, `rank R (local rank L on HOST): ...`, raised as a
LaunchError whose exit status is 2 when that rank stopped on bad input and 1 otherwise (killed,
crashed, out of memory, hung).

Which failure explains the others, first to last: a rank that stopped on bad input; a rank that
died (a signal other than SIGTERM, or an exit status of its own); a rank ended by SIGTERM (what
torchrun sends the ranks still running, a hung one among them); a rank that only lost the others
(`LOST_PEERS_EXIT`). Ties go to the earlier failure, then the lower rank. A rank ended by a
signal says nothing itself, so the line adds what a rank that lost it reported (a timeout names
a hung rank, a closed connection a dead one). When only ranks that lost the others failed and a
rank of this node is missing from torchrun's failures (a hung rank it stopped after collecting
them), the line names that rank.
"""

from __future__ import annotations

import copy
import logging
import os
import signal
import socket
from collections.abc import Mapping, Sequence
from typing import Any, NoReturn

from aerialvla.kernel.errors import AerialVLAError
from aerialvla.vla.distributed import LOST_PEERS_EXIT

COMMAND = "train"  # the one command a launch runs
BAD_INPUT_EXIT = 2


class LaunchError(AerialVLAError, RuntimeError):
    """The launch could not start (bad torchrun options) or a rank failed; `code` is the exit status."""

    def __init__(self, message: str, code: int = BAD_INPUT_EXIT) -> None:
        super().__init__(message)
        self.code = code


def launch(argv: Sequence[str]) -> None:
    """Run torchrun with `argv`: its options, then `train` and train's options."""
    from torch.distributed import run as torchrun
    from torch.distributed.elastic.multiprocessing.api import SignalException
    from torch.distributed.elastic.multiprocessing.errors import ChildFailedError
    from torch.distributed.elastic.rendezvous import RendezvousError

    if COMMAND not in argv:
        raise LaunchError(f"give torchrun's options, then `{COMMAND}` and its options "
                          f"(aerialvla-data torchrun --nproc-per-node N {COMMAND} --run RUN ...)")
    parser = torchrun.get_args_parser()

    def refuse(message: str) -> NoReturn:
        raise LaunchError(f"torchrun: {message}")

    parser.error = refuse  # type: ignore[method-assign]  # argparse would print its usage, then exit
    parser.allow_abbrev = False  # else train's --run reads as an abbreviation of torchrun's --run-path
    args = parser.parse_args(list(argv))
    if args.training_script != COMMAND:
        raise LaunchError(f"give torchrun's options, then `{COMMAND}` and its options "
                          f"(found {args.training_script!r} where `{COMMAND}` goes)")
    if args.module or args.no_python or args.run_path:
        raise LaunchError("-m, --no-python and --run-path choose what torchrun runs; here each rank runs "
                          f"`python -m aerialvla.cli {COMMAND}`")
    args.module, args.training_script = True, "aerialvla.cli"
    args.training_script_args = [COMMAND, *args.training_script_args]
    _quiet_torchrun()
    try:  # the values argparse let through (--nnodes 2:1, --rdzv-conf ...), checked as torchrun's run checks them
        config, _, _ = torchrun.config_from_args(copy.copy(args))
    except (AssertionError, RuntimeError, ValueError) as e:
        raise LaunchError(f"torchrun: {e}") from None
    try:
        torchrun.run(args)
    except ChildFailedError as e:
        rank, failure = root_cause(e.failures)
        raise LaunchError(describe(rank, failure, e.failures, config.nproc_per_node),
                          BAD_INPUT_EXIT if failure.exitcode == BAD_INPUT_EXIT else 1) from None
    except SignalException as e:
        raise LaunchError(f"the launcher received {e.sigval.name}: torchrun stopped this node's ranks", 1) from None
    except RendezvousError as e:  # the nodes never met: a wrong endpoint, a node missing past the timeout
        raise LaunchError(f"torchrun's rendezvous failed: {str(e).splitlines()[0] if str(e) else type(e).__name__}",
                          1) from None


def _quiet_torchrun() -> None:
    """Leave out torchrun's own log lines (each rank it stops, the thread-count banner): the one line
    says what failed. torchrun's LOGLEVEL variable, when set, keeps them."""
    if "LOGLEVEL" in os.environ:
        return
    for handler in logging.getLogger("torch.distributed").handlers:  # its loggers all end here
        handler.setLevel(logging.CRITICAL)


def _kind(failure: Any) -> int:
    if failure.exitcode == BAD_INPUT_EXIT:
        return 0
    if failure.exitcode == LOST_PEERS_EXIT:
        return 3
    return 2 if failure.exitcode == -signal.SIGTERM else 1


def root_cause(failures: Mapping[int, Any]) -> tuple[int, Any]:
    """(global rank, torchrun's ProcessFailure) of the failure that explains the others."""
    rank = min(failures, key=lambda r: (_kind(failures[r]), failures[r].timestamp, r))
    return rank, failures[rank]


def _reported(failure: Any) -> str | None:
    """The rank's own line (`distributed.report_failure`), if it wrote one."""
    message = failure.message
    return message["message"] if isinstance(message, dict) and message.get("message") else None


def describe(rank: int, failure: Any, failures: Mapping[int, Any], nproc_per_node: int | None = None) -> str:
    """The one line: the root-cause rank, and what happened to it."""
    host = socket.gethostname()
    where = f"rank {rank} (local rank {failure.local_rank} on {host})"
    own = _reported(failure)
    if failure.exitcode == LOST_PEERS_EXIT and own is not None and nproc_per_node is not None:
        # torchrun collects the failures when the first rank ends: a hung rank it stops afterwards
        # may be missing, and it is the one the rank that gave up lost (not that rank itself)
        seen = {f.local_rank for f in failures.values()}
        missing = [lr for lr in range(nproc_per_node) if lr not in seen]
        if missing:
            offset = rank - failure.local_rank  # this node's first global rank
            return (f"rank {offset + missing[0]} (local rank {missing[0]} on {host}) had not ended when torchrun "
                    f"collected the failures (it did not answer); rank {rank} {own}")
    if own is not None:
        return f"{where}: {own}"
    what = (f"ended by {failure.signal_name()}" if failure.exitcode < 0
            else f"exited with status {failure.exitcode} (its output above says why)")
    lost = sorted(r for r, f in failures.items() if f.exitcode == LOST_PEERS_EXIT and _reported(f))
    if lost:
        return f"{where} {what}; rank {lost[0]} {_reported(failures[lost[0]])}"
    return f"{where} {what}; the job stopped"
