"""What a run prints while it runs (envs.progress): due lines only, step/total, SPS and ETA, a bar only on a terminal."""

import io

from envs.progress import Progress


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_a_line_is_printed_when_due_with_step_sps_and_eta():
    clock, out = Clock(), io.StringIO()
    progress = Progress(1000, every=10.0, stream=out, clock=clock)
    clock.now += 5
    assert not progress.update(50)  # not yet due
    clock.now += 5
    assert progress.update(100, lambda: "eps 0.50")
    assert out.getvalue() == "step 100/1,000 (10%) SPS 10 elapsed 0:10 ETA 1:30 eps 0.50\n"
    clock.now += 1
    assert not progress.update(110) and progress.update(110, force=True)
    assert out.getvalue().count("\n") == 2


def test_the_extra_text_is_formatted_only_when_a_line_is_printed():
    clock, calls = Clock(), []
    progress = Progress(10, stream=io.StringIO(), clock=clock)
    progress.update(1, lambda: calls.append(1) or "")
    assert calls == []


def test_on_a_terminal_the_line_rewrites_itself_and_ends_with_a_newline():
    clock, out = Clock(), Terminal()
    progress = Progress(100, every=1.0, stream=out, clock=clock)
    clock.now += 1
    progress.update(50)
    assert out.getvalue().startswith("\r[###############...............] step 50/100 (50%)")
    progress.message("eval @ 50 steps")
    assert out.getvalue().endswith("\neval @ 50 steps\n")
