"""`aerialvla-data torchrun`'s own rules, without launching anything: its usage errors are one line,
and which failed rank the one line of a failed job names."""

import signal
import socket
from types import SimpleNamespace

import pytest
from cli_errors import one_error_line
from typer.testing import CliRunner

from aerialvla.cli import app
from aerialvla.vla.distributed import LOST_PEERS_EXIT
from aerialvla.vla.launch import describe, root_cause


def failure(exitcode, timestamp=100, message=None, local_rank=0):
    """torchrun's ProcessFailure as the launcher reads it: `message` a dict when the rank wrote one."""
    own = {"message": message, "extraInfo": {"py_callstack": message, "timestamp": str(timestamp)}} if message else ""
    signame = signal.Signals(-exitcode).name if exitcode < 0 else "<N/A>"
    return SimpleNamespace(exitcode=exitcode, timestamp=timestamp, message=own, local_rank=local_rank,
                           signal_name=lambda: signame)


LOST = "lost the other ranks while summing the gradients: another rank stopped, or did not answer within 3 s (Timed out)"


@pytest.mark.parametrize("failures, rank", [
    # bad input first, even when it came later than a rank torchrun stopped
    ({0: failure(-signal.SIGTERM, 100), 1: failure(2, 101, "run folder x does not exist")}, 1),
    # a death (SIGKILL, a segfault, a traceback's status 1) before the ranks it took down
    ({0: failure(LOST_PEERS_EXIT, 100, LOST), 1: failure(-signal.SIGKILL, 101)}, 1),
    ({0: failure(-signal.SIGTERM, 100), 1: failure(1, 100)}, 1),
    ({0: failure(-signal.SIGSEGV, 101), 1: failure(-signal.SIGTERM, 100)}, 0),
    # a hung rank torchrun ended before the rank that timed out waiting for it
    ({0: failure(LOST_PEERS_EXIT, 100, LOST), 1: failure(-signal.SIGTERM, 104)}, 1),
    # the same kind: the earlier, then the lower rank
    ({0: failure(2, 101, "a"), 1: failure(2, 100, "a")}, 1),
    ({2: failure(2, 100, "a"), 1: failure(2, 100, "a")}, 1),
    # a node whose ranks only lost the others (the dead rank was on another node)
    ({4: failure(LOST_PEERS_EXIT, 100, LOST, 0), 5: failure(LOST_PEERS_EXIT, 101, LOST, 1)}, 4),
])
def test_the_line_names_the_rank_that_explains_the_others(failures, rank):
    assert root_cause(failures)[0] == rank


def test_the_line_says_what_happened_to_that_rank():
    host = socket.gethostname()
    failures = {0: failure(LOST_PEERS_EXIT, 100, LOST), 1: failure(-signal.SIGTERM, 104, local_rank=1)}
    assert describe(1, failures[1], failures) == f"rank 1 (local rank 1 on {host}) ended by SIGTERM; rank 0 {LOST}"
    alone = {1: failure(-signal.SIGKILL, 100, local_rank=1)}
    assert describe(1, alone[1], alone) == f"rank 1 (local rank 1 on {host}) ended by SIGKILL; the job stopped"
    bad = {0: failure(2, 100, "run folder x does not exist")}
    assert describe(0, bad[0], bad) == f"rank 0 (local rank 0 on {host}): run folder x does not exist"
    # torchrun collected the failures before it stopped the hung rank 1: rank 1 is named, not rank 0
    gave_up = {0: failure(LOST_PEERS_EXIT, 100, LOST)}
    assert describe(0, gave_up[0], gave_up, 2) == (f"rank 1 (local rank 1 on {host}) had not ended when torchrun "
                                                  f"collected the failures (it did not answer); rank 0 {LOST}")
    # ranks 4 and 5 of the second node: its rank 5 hung
    second = {4: failure(LOST_PEERS_EXIT, 100, LOST)}
    assert describe(4, second[4], second, 2).startswith(f"rank 5 (local rank 1 on {host}) had not ended")
    # every local rank failed, only by losing the others: the dead rank was on another node
    both = {4: failure(LOST_PEERS_EXIT, 100, LOST, 0), 5: failure(LOST_PEERS_EXIT, 101, LOST, 1)}
    assert describe(4, both[4], both, 2) == f"rank 4 (local rank 0 on {host}): {LOST}"
    crashed = {3: failure(1, 100, local_rank=3)}
    assert describe(3, crashed[3], crashed) == (f"rank 3 (local rank 3 on {host}) exited with status 1 (its output "
                                                "above says why); the job stopped")


@pytest.mark.parametrize("args, needle", [
    (["--nproc-per-node", "2"], "give torchrun's options, then `train` and its options"),
    (["--nproc-per-node", "2", "-m", "train"], "-m, --no-python and --run-path choose what torchrun runs"),
    (["--nproc-per-node", "2", "--no-python", "train"], "-m, --no-python and --run-path choose what torchrun runs"),
    (["--nnodes", "two", "--nproc-per-node", "2", "train"], "torchrun: "),
    (["--nproc-per-node", "2", "--bogus", "train"], "torchrun: unrecognized arguments: --bogus"),
    (["--nproc-per-node", "2", "eval", "train"], "found 'eval' where `train` goes"),
])
def test_bad_launches_are_one_line_before_any_process_starts(args, needle):
    one_error_line(CliRunner().invoke(app, ["torchrun", *args]), needle)
