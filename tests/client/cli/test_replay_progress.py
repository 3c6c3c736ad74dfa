"""`actseg replay --to` shows its progress on stderr only when stderr is a terminal, and not with --quiet."""
import io

from actseg.client.cli.commands.replay import _Progress


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_progress_is_drawn_on_a_terminal():
    out = _Terminal()
    with _Progress(240, 1 / 120, enabled=True, file=out) as progress:
        for sent in range(0, 241, 60):
            progress.update(sent)
    text = out.getvalue()
    assert "replaying" in text and "240/240" in text and "2.0 / 2.0 s" in text


def test_no_progress_in_a_pipe_or_with_quiet():
    for out, enabled in ((io.StringIO(), True), (_Terminal(), False)):
        with _Progress(240, 1 / 120, enabled=enabled, file=out) as progress:
            progress.update(120)
        assert out.getvalue() == ""
