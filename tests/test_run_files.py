"""What a run writes: its owner's only whatever the umask, and no secret in it (issue 26)."""

import os
import stat

from stack_helpers import cli_run

from sas_base.node import SECRET_LOG_TARGET, quiet_secrets


def test_zenohs_config_dump_is_kept_out_of_any_log_level():
    assert quiet_secrets("trace") == f"trace,{SECRET_LOG_TARGET}=info"
    assert quiet_secrets("zenoh=debug") == f"zenoh=debug,{SECRET_LOG_TARGET}=info"
    # the user's own directive for that target (or one below it) is replaced, the rest kept
    given = f"{SECRET_LOG_TARGET}=trace,zenoh_transport=debug,{SECRET_LOG_TARGET}::x=debug"
    assert quiet_secrets(given) == f"zenoh_transport=debug,{SECRET_LOG_TARGET}=info"


def test_a_debug_logged_run_writes_no_password_and_only_private_files(tmp_path, monkeypatch):
    # RUST_LOG as the README documents it, and the loosest umask, inherited by the CLI
    monkeypatch.setenv("RUST_LOG", "zenoh=debug")
    previous = os.umask(0)  # 000: files 0666 and folders 0777 unless the stack sets its own
    try:
        done, run_dir = cli_run(tmp_path, "--no-monitor")
    finally:
        os.umask(previous)
    credentials = run_dir / "zenoh"  # the nodes' configs: the only place a password belongs
    passwords = [
        line.split(":", 1)[1].strip()
        for line in (credentials / "router.dictionary").read_text().splitlines()
        if ":" in line
    ]
    assert len(passwords) >= 4 and all(len(p) >= 24 for p in passwords)
    modes, leaks = {".": stat.S_IMODE(os.stat(run_dir).st_mode)}, []
    logged = 0
    for root, dirs, files in os.walk(run_dir):
        for name in dirs + files:
            path = os.path.join(root, name)
            modes[os.path.relpath(path, run_dir)] = stat.S_IMODE(os.lstat(path).st_mode)
            if name in files and not path.startswith(str(credentials)):
                text = open(path, "rb").read()
                logged += text.count(b"DEBUG")
                leaks += [(name, p) for p in passwords if p.encode() in text]
    printed = done.stdout + done.stderr
    leaks += [("output", p) for p in passwords if p in printed]
    assert logged > 100  # the run was debug-logged indeed
    assert not leaks, leaks
    assert {"summary.json", "trace.csv", "sas_service.log", "zenoh"} <= set(modes), sorted(modes)
    shared = {path: oct(mode) for path, mode in modes.items() if mode & 0o077}
    assert not shared, shared  # group and others: no access to anything of the run
    folders = [p for p in modes if os.path.isdir(os.path.join(run_dir, p))]
    assert all(modes[p] == 0o700 for p in folders), {p: oct(modes[p]) for p in folders}
