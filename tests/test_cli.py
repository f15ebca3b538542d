"""The stable CLI end to end, as separate processes, on the real UJI v1 copy."""

import json
import subprocess
import sys

import pytest


def quill(*args, check=True):
    proc = subprocess.run(
        [sys.executable, "-m", "quill.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    if check and proc.returncode != 0:
        raise AssertionError(f"quill {args} failed ({proc.returncode}):\n{proc.stderr}")
    return proc


@pytest.fixture(scope="module")
def models(tmp_path_factory, uji_v1_dir):
    out = tmp_path_factory.mktemp("models")
    proc = quill("train", "--data", uji_v1_dir, "--chars", "abA", "--out", out)
    assert "trained 3 characters from 54 samples" in proc.stdout
    return out


def test_data_stats(uji_v1_dir):
    out = quill("data", "stats", "--data", uji_v1_dir).stdout
    assert "1116 samples kept, 0 skipped" in out
    assert "9 writers" in out


def test_sample_json_shape(models):
    doc = json.loads(
        quill(
            "sample",
            "--model",
            models,
            "--char",
            "a",
            "--count",
            "3",
            "--seed",
            "4",
            "--format",
            "json",
        ).stdout
    )
    assert doc["char"] == "a" and len(doc["samples"]) == 3
    assert doc["model"]["version"] == 1 and len(doc["model"]["hash"]) == 64
    stroke = doc["samples"][0]["strokes"][0]
    assert len(stroke["t"]) == len(stroke["x"]) == len(stroke["y"]) == 100
    assert min(stroke["x"]) >= 0 and min(stroke["y"]) >= -1e-9  # origin at lower left
    again = json.loads(
        quill(
            "sample",
            "--model",
            models,
            "--char",
            "a",
            "--count",
            "3",
            "--seed",
            "4",
            "--format",
            "json",
        ).stdout
    )
    assert again == doc  # seeded and reproducible


@pytest.mark.parametrize("fmt", ["png", "svg"])
def test_sample_pictures(models, tmp_path, fmt):
    out = tmp_path / f"a.{fmt}"
    quill("sample", "--model", models, "--char", "A", "--count", "4", "--format", fmt, "--out", out)
    head = out.read_bytes()[:200]
    assert head.startswith(b"\x89PNG") if fmt == "png" else b"<svg" in head or b"<?xml" in head


def test_helpful_errors(models, tmp_path):
    p = quill("sample", "--model", models, "--char", "z", check=False)
    assert p.returncode == 2 and "no model for 'z'" in p.stderr and "quill train" in p.stderr
    p = quill("train", "--data", tmp_path / "nope", "--out", tmp_path, check=False)
    assert p.returncode == 2 and "data path not found" in p.stderr


def test_no_data_configured_says_how(monkeypatch, tmp_path):
    import quill.datasets as ds

    monkeypatch.delenv("QUILL_DATA", raising=False)
    monkeypatch.setattr(ds, "PROJECT_ROOT", tmp_path / "project")
    with pytest.raises(ds.NoDataError, match="QUILL_DATA"):
        ds.load_paths(None)


# --- the command line itself: help, version, completion, errors, overwrite, lazy loading -----


def _tree():
    """(path, click command) of every command and group under `quill`, loading each module."""
    import typer
    from quill.cli import app
    from typer.core import TyperGroup

    root = typer.main.get_command(app)
    todo = [("quill", root)]
    while todo:
        path, command = todo.pop()
        yield path, command
        if isinstance(command, TyperGroup):
            ctx = typer.Context(command, info_name=path, obj={})
            for name in command.list_commands(ctx):
                sub = command.get_command(ctx, name)
                assert sub is not None, f"{path} {name}: listed but not defined"
                todo.append((f"{path} {name}", sub))


def test_every_command_option_and_argument_has_help():
    from quill.cli import COMMANDS

    seen, missing = set(), []
    for path, command in _tree():
        seen.add(path)
        if path != "quill" and not (command.help or command.short_help):
            missing.append(path)
        for param in command.params:
            if not (getattr(param, "help", None) or "").strip():
                missing.append(f"{path} {param.opts[0] if param.opts else param.name}")
    assert not missing, f"no help text: {missing}"
    assert {f"quill {name}" for name in COMMANDS} <= seen
    assert {"quill data stats", "quill recordings repair"} <= seen


def test_listed_summary_is_the_command_short_help():
    """`quill --help` shows the table's summaries; a loaded command shows the same."""
    from quill.cli import COMMANDS

    for path, command in _tree():
        name = path.removeprefix("quill ")
        if name in COMMANDS:
            assert command.short_help == COMMANDS[name].summary, name


def test_version_is_the_distribution_version():
    from importlib.metadata import version

    proc = quill("--version")
    assert proc.stdout.strip() == f"quill {version('quill-handwriting')}"


def test_help_lists_every_command_without_importing_them():
    """`quill --help` imports no command module, no service, no heavy library."""
    code = (
        "import sys; from quill.cli import COMMANDS, main; rc = main(['--help']); "
        "heavy = ('numpy', 'sklearn', 'scipy', 'matplotlib', 'pinocchio', 'zenoh', "
        "'pydantic', 'quill_services', 'quill.commands.learn', 'quill.commands.data'); "
        "loaded = sorted(m for m in sys.modules if m.split('.')[0] in heavy or m in heavy); "
        "print('LOADED', loaded); sys.exit(rc)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "LOADED []" in proc.stdout, proc.stdout[-500:]
    from quill.cli import COMMANDS

    assert all(name in proc.stdout for name in COMMANDS)


def test_a_command_help_imports_only_what_it_needs():
    code = (
        "import sys; from quill.cli import main; rc = main(['data', 'stats', '--help']); "
        "print('LOADED', sorted(m for m in ('sklearn', 'pinocchio', 'matplotlib', "
        "'quill_services', 'quill.commands.controller') if m in sys.modules)); sys.exit(rc)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "--no-cache" in proc.stdout and "LOADED []" in proc.stdout, proc.stdout[-500:]


def test_shell_completion_script_and_completions():
    import os

    # typer detects the shell from the process tree (none when the tests run detached, e.g.
    # under nohup); its switch for tests takes the shell from the argument instead
    env = {**os.environ, "_TYPER_COMPLETE_TEST_DISABLE_SHELL_DETECTION": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "quill.cli", "--show-completion", "bash"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    script = proc.stdout
    assert "_QUILL_COMPLETE=complete_bash" in script and "complete " in script
    env = {**os.environ, "_QUILL_COMPLETE": "complete_bash"}
    for words, expected in (("quill rec", {"recorder", "recordings"}), ("quill bench ", {"eval"})):
        env |= {"COMP_WORDS": words, "COMP_CWORD": str(len(words.split(" ")) - 1)}
        proc = subprocess.run(
            [sys.executable, "-m", "quill.cli"], env=env, capture_output=True, text=True, timeout=60
        )
        assert expected <= set(proc.stdout.split()), (words, proc.stdout, proc.stderr)


@pytest.mark.parametrize(
    "args, named",
    [
        (("sample", "--char", "a", "--count", "many"), "--count"),
        (("sample", "--char", "a", "--count", "0"), "--count"),
        (("sample", "--char", "a", "--deform", "wobble=1"), "--deform"),
        (("sample", "--char", "a", "--format", "gif"), "--format"),
        (("bench", "nonesuch"), "nonesuch"),
        (("data", "stats", "--bogus"), "--bogus"),
        (("nonesuch",), "nonesuch"),
    ],
)
def test_a_bad_option_is_one_line_and_exit_2(args, named, tmp_path):
    proc = quill(*args, "--model", tmp_path, check=False) if args[0] == "sample" else None
    proc = proc or quill(*args, check=False)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert named in lines[0] and lines[0].startswith("quill"), lines[0]


def test_an_existing_out_file_is_refused_without_force(models, tmp_path):
    for fmt in ("json", "png"):
        out = tmp_path / f"a.{fmt}"
        out.write_text("keep me")
        proc = quill("sample", "--model", models, "--char", "a", "--format", fmt, "--out", out,
                     check=False)  # fmt: skip
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert proc.returncode == 2 and len(lines) == 1, proc.stderr
        assert str(out) in lines[0] and "--force" in lines[0], lines[0]
        assert out.read_text() == "keep me"
        quill("sample", "--model", models, "--char", "a", "--format", fmt, "--out", out, "--force")
        assert out.read_bytes() != b"keep me"


def test_train_refuses_to_replace_snapshots_without_force(models, uji_v1_dir):
    before = {p.name: p.stat().st_mtime_ns for p in models.glob("char-*.snap")}
    proc = quill("train", "--data", uji_v1_dir, "--chars", "a", "--out", models, check=False)
    assert proc.returncode == 2 and "char-0061.snap exists" in proc.stderr, proc.stderr
    assert "--force" in proc.stderr
    assert before == {p.name: p.stat().st_mtime_ns for p in models.glob("char-*.snap")}


def test_list_options_take_several_values_after_one_flag():
    from quill.commands.lazy import spread

    greedy = frozenset({"--data"})
    assert spread(["--data", "a", "b", "--chars", "x", "c"], greedy) == [
        "--data", "a", "--data", "b", "--chars", "x", "c"
    ]  # fmt: skip
    assert spread(["--data=a", "b", "--", "c"], greedy) == ["--data=a", "--data", "b", "--", "c"]
    assert spread(["w", "--data", "a", "--json"], greedy) == ["w", "--data", "a", "--json"]


def test_internal_errors_are_one_line_unless_quill_traceback(monkeypatch, capsys):
    import quill.commands.data as data_cmd
    from quill.cli import main

    def boom(*_a, **_k):
        raise RuntimeError("kaput\nsecond line")

    monkeypatch.setattr(data_cmd, "load_paths", boom)
    monkeypatch.delenv("QUILL_TRACEBACK", raising=False)
    assert main(["data", "stats"]) == 70
    err = capsys.readouterr().err
    assert err == "quill data stats: internal error: RuntimeError: kaput second line\n"
    monkeypatch.setenv("QUILL_TRACEBACK", "1")
    with pytest.raises(RuntimeError, match="kaput"):
        main(["data", "stats"])


def test_bench_json_is_one_object_per_line_with_the_bench_name_first(monkeypatch, capsys):
    import types

    import quill.commands.bench as bench_cmd
    from quill.benchmark import row
    from quill.cli import main

    seen = []

    def run(options):
        seen.append(options)
        yield row("fit_ms", 1.23456789, "ms", n=3)
        yield row("share", 0.5)
        yield row("rank", float("nan"))  # a constant measure's Spearman: null, valid JSON

    monkeypatch.setitem(sys.modules, "fake_bench", types.SimpleNamespace(run=run))
    monkeypatch.setitem(bench_cmd.BENCHES, "fake", "fake_bench")
    assert main(["bench", "fake", "--json", "--quick", "--data", "a", "b"]) == 0
    assert capsys.readouterr().out.splitlines() == [
        '{"bench": "fake", "metric": "fit_ms", "value": 1.234568, "unit": "ms", "n": 3}',
        '{"bench": "fake", "metric": "share", "value": 0.5, "unit": ""}',
        '{"bench": "fake", "metric": "rank", "value": null, "unit": ""}',
    ]
    (options,) = seen
    assert (options.name, options.data, options.json, options.quick) == (
        "fake",
        ["a", "b"],
        True,
        True,
    )
