"""The CLI's bad-input contract, checked one way by every command's tests."""


def one_error_line(result, *needles: str) -> str:
    """Exit 2, no traceback, exactly one `error: ...` line on stderr holding every needle."""
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]
