"""Progress reporting (isac_sim.progress): one line per stage when stderr is not a terminal."""

import io

from isac_sim.progress import LineProgress, progress_bar


def test_log_file_gets_one_line_per_stage():
    out = io.StringIO()
    seen = list(progress_bar(range(3), desc="rendering", unit="frame", stream=out))
    assert seen == [0, 1, 2]
    text = out.getvalue()
    assert text.startswith("rendering 3 frames ... done in ") and text.endswith(" s\n")
    assert text.count("\n") == 1 and "\r" not in text


def test_manual_updates_and_an_early_stop():
    out = io.StringIO()
    bar = progress_bar(total=162, desc="ray tracing", unit="link", stream=out)
    assert isinstance(bar, LineProgress)
    assert out.getvalue() == "ray tracing 162 links ... "  # the stage shows while it runs
    for _ in range(2):
        bar.update(81)
    bar.close()
    bar.close()  # idempotent
    assert out.getvalue().startswith("ray tracing 162 links ... done in ")
    out = io.StringIO()
    for k in progress_bar(range(10), desc="rendering", unit="frame", stream=out):
        if k == 4:
            break
    assert "stopped after 4 of 10 frames (" in out.getvalue()


def test_unknown_total_and_disabled():
    out = io.StringIO()
    list(progress_bar((x for x in "ab"), desc="loading", unit="file", stream=out))
    assert out.getvalue().startswith("loading ... done, 2 files in ")
    out = io.StringIO()
    bar = progress_bar(range(3), desc="rendering", enabled=False, stream=out)
    assert list(bar) == [0, 1, 2]
    bar.update(1)
    bar.close()
    assert out.getvalue() == ""


def test_terminal_gets_a_tqdm_bar():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    out = Tty()
    bar = progress_bar(range(2), desc="rendering", unit="frame", stream=out)
    assert type(bar).__name__ == "tqdm"
    list(bar)
    assert "\r" in out.getvalue()


def test_library_bars_only_on_a_terminal():
    """vo's and the sweep's own tqdm bars are shown on a terminal only (the stage logs a line
    elsewhere), and never when progress is off."""
    import io

    from isac_sim.progress import bars_wanted

    class Tty(io.StringIO):
        def isatty(self):
            return True

    assert bars_wanted(True, Tty()) and not bars_wanted(False, Tty())
    assert not bars_wanted(True, io.StringIO())
