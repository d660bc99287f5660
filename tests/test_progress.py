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


def test_a_line_is_printed_when_due_with_step_sps_and_eta_measured_after_warm_up():
    clock, out = Clock(), io.StringIO()
    progress = Progress(1000, every=10.0, stream=out, clock=clock, note="compiling")
    clock.now += 5
    assert not progress.update(50)  # not yet due
    clock.now += 25  # a slow start: the kernels compile
    assert progress.update(100, lambda: "eps 0.50")
    assert out.getvalue() == "compiling\nstep 100/1,000 (10%) warming up, elapsed 0:30 eps 0.50\n"  # no rate yet
    clock.now += 10
    assert progress.update(300)  # 200 steps in the 10 s since the first line: 20 SPS, 700 steps left
    assert out.getvalue().splitlines()[-1] == "step 300/1,000 (30%) SPS 20 elapsed 0:40 ETA 0:35"
    clock.now += 1
    assert not progress.update(310) and progress.update(310, force=True)
    assert out.getvalue().count("\n") == 4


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
