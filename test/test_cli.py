"""fusion-poly CLI: subcommand discovery, --help, --version, UserError handling."""
import textwrap

import pytest

from fusion_poly_ros import __version__, cli

GREET = '''
NAME = "greet"
HELP = "say hello to someone"


def add_arguments(parser):
    parser.add_argument("who")


def run(args):
    if args.who == "nobody":
        from fusion_poly_ros.errors import UserError
        raise UserError("cannot greet nobody")
    print(f"hello {args.who}")
    return 0
'''

COUNT = '''
NAME = "count-up"
HELP = "count from one"


def add_arguments(parser):
    parser.add_argument("--to", type=int, default=3)


def run(args):
    print(" ".join(str(i) for i in range(1, args.to + 1)))
    return 7
'''


def _make_package(root, name, modules):
    pkg = root / name
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    for mod_name, source in modules.items():
        (pkg / f"{mod_name}.py").write_text(textwrap.dedent(source))
    return name


@pytest.fixture
def fake_commands(tmp_path, monkeypatch):
    """A throwaway commands package on sys.path: two commands and a private helper module."""
    monkeypatch.syspath_prepend(str(tmp_path))
    return _make_package(tmp_path, "fake_cmds_ok", {
        "greet": GREET,
        "counting": COUNT,
        "_helpers": "raise AssertionError('private modules must not be imported')\n",
    })


def test_help_lists_discovered_subcommands(fake_commands, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--help"], package=fake_commands)
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert "greet" in out and "say hello to someone" in out
    assert "count-up" in out and "count from one" in out
    assert "_helpers" not in out


def test_discovery_keys_by_declared_name(fake_commands):
    commands = cli.discover_commands(fake_commands)
    assert sorted(commands) == ["count-up", "greet"]
    assert commands["count-up"].__name__ == f"{fake_commands}.counting"


def test_subcommand_runs_and_its_status_is_returned(fake_commands, capsys):
    assert cli.main(["count-up", "--to", "4"], package=fake_commands) == 7
    assert capsys.readouterr().out == "1 2 3 4\n"


def test_user_error_exits_2_with_message(fake_commands, capsys):
    assert cli.main(["greet", "nobody"], package=fake_commands) == 2
    captured = capsys.readouterr()
    assert captured.err == "fusion-poly greet: error: cannot greet nobody\n"
    assert captured.out == ""


def test_other_exceptions_are_not_swallowed(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    pkg = _make_package(tmp_path, "fake_cmds_crash", {"boom": GREET.replace(
        'print(f"hello {args.who}")', 'raise ZeroDivisionError("bug")')})
    with pytest.raises(ZeroDivisionError):
        cli.main(["greet", "x"], package=pkg)


def test_missing_subcommand_is_a_usage_error(fake_commands, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main([], package=fake_commands)
    assert exit_info.value.code == 2
    assert "COMMAND" in capsys.readouterr().err


def test_version(fake_commands, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--version"], package=fake_commands)
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == f"fusion-poly {__version__}"


def test_module_missing_protocol_is_named(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    pkg = _make_package(tmp_path, "fake_cmds_bad", {"half": 'NAME = "half"\nHELP = "h"\n'})
    with pytest.raises(RuntimeError, match=r"fake_cmds_bad\.half: .*lacks add_arguments, run"):
        cli.discover_commands(pkg)


def test_duplicate_names_are_rejected(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    pkg = _make_package(tmp_path, "fake_cmds_dup", {"a_greet": GREET, "b_greet": GREET})
    with pytest.raises(RuntimeError, match=r"fake_cmds_dup\.b_greet: command name 'greet' already used"):
        cli.discover_commands(pkg)


def test_real_commands_package_follows_the_protocol():
    for name, module in cli.discover_commands().items():
        assert module.NAME == name and module.HELP
        assert callable(module.add_arguments) and callable(module.run)


@pytest.mark.parametrize("command", ["ablation", "convert", "eval", "robustness", "tune"])
def test_dataset_arguments_are_shared_and_check_the_split(command, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main([command, "x", "--help"] if command == "eval" else [command, "--help"])
    assert exit_info.value.code == 0
    usage = capsys.readouterr().out
    assert "--dataroot" in usage and "--version" in usage and "mini_val" in usage
    with pytest.raises(SystemExit) as exit_info:
        cli.main([command, "--dataroot", "D", "--split", "holdout"])
    assert exit_info.value.code == 2
    assert "invalid choice: 'holdout'" in capsys.readouterr().err
