"""Progress written to a file: a line per tenth of the total, no carriage returns."""

from __future__ import annotations

import io

from shared.progress import LineProgress, progress


def test_a_line_per_tenth_and_one_where_it_stopped_short_unless_said_already():
    out = io.StringIO()
    bar = LineProgress(300.0, "sim s", file=out)
    for t in (10.0, 29.9, 30.0, 31.0, 95.0, 150.0):  # 10 % at 30 s; 95 s jumps 20 % to 30 %
        bar.n = t
        bar.set_postfix_str(f"at {t:g}")
        bar.refresh()
    bar.close()
    bar.close()  # once only
    lines = out.getvalue().splitlines()
    assert lines == [" 10% 30/300 sim s at 30", " 32% 95/300 sim s at 95", " 50% 150/300 sim s at 150"]
    out2 = io.StringIO()
    bar = LineProgress(300.0, "sim s", file=out2)
    bar.n = 140.0
    bar.refresh()
    bar.n = 161.0  # ended at 161 s, between two tenths: the close says where
    bar.close()
    assert out2.getvalue().splitlines() == [" 47% 140/300 sim s", " 54% 161/300 sim s"]
    assert "\r" not in out.getvalue()


def test_counting_episodes_to_the_end_prints_ten_lines_and_nothing_more_on_close():
    out = io.StringIO()
    bar = LineProgress(20, "episodes", file=out)
    bar.set_description_str("benchmark")
    for _ in range(20):
        bar.update(1)
    bar.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 10 and lines[0] == "benchmark:  10% 2/20 episodes"
    assert lines[-1] == "benchmark: 100% 20/20 episodes"


def test_a_file_gets_line_progress_and_a_terminal_gets_tqdm():
    assert isinstance(progress(5, "x", file=io.StringIO()), LineProgress)

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    bar = progress(5, "x", file=Tty())
    assert type(bar).__name__ == "tqdm"
    bar.close()
