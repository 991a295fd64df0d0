"""The CLI's bad-input contract, checked one way by every command's tests."""

import subprocess


def one_error_line(result, *needles: str) -> str:
    """Exit 2, no traceback, exactly one `error: ...` line on stderr holding every needle; `result`
    is a typer `CliRunner` result or a `subprocess.CompletedProcess` of the installed command."""
    if isinstance(result, subprocess.CompletedProcess):
        code, output, stderr = result.returncode, result.stdout + result.stderr, result.stderr
    else:
        code, output, stderr = result.exit_code, result.output, result.stderr
    assert code == 2, output
    assert "Traceback" not in output
    lines = stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]
