"""The progress line: drawn on a terminal only, with an ETA, never on stdout."""

import io

from jaxmoc.progress import Progress


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_a_terminal_gets_a_bar_with_counts_and_an_eta_then_one_final_line():
    screen = Terminal()
    bar = Progress("compress", total=4, stream=screen)
    bar.start -= 10.0  # ten seconds in
    bar.update(1, note="walk.bvh")
    line = screen.getvalue().rsplit("\r", 1)[-1]
    assert line.startswith("compress  [######------------------] 1/4  walk.bvh  0:10, about 0:30 left")
    bar.update(total=8)  # one more unit, and the estimate revised
    assert "2/8" in screen.getvalue().rsplit("\r", 1)[-1] and "about 0:30 left" in screen.getvalue()
    bar.close(note="done")
    assert screen.getvalue().endswith("\n") and screen.getvalue().count("\n") == 1


def test_a_pipe_or_quiet_gets_nothing():
    for stream, enabled in ((io.StringIO(), None), (Terminal(), False)):
        bar = Progress("eval", total=3, stream=stream, enabled=enabled)
        bar.update(note="x")
        bar.print("a result line", file=io.StringIO())
        bar.close()
        assert stream.getvalue() == ""


def test_results_print_above_the_bar(capsys):
    screen = Terminal()
    bar = Progress("decompress", total=2, stream=screen)
    bar.update(1, note="a.jmoc")
    bar.print("a.jmoc -> a.bvh")
    assert capsys.readouterr().out == "a.jmoc -> a.bvh\n"
    # the bar was erased before the line and drawn again after it
    assert screen.getvalue().count("decompress") == 2 and "\r" + " " * 10 in screen.getvalue()
