"""What a run writes: its owner's only, whatever the umask (issue 26)."""

import os
import stat

from stack_helpers import cli_run


def test_run_folder_and_records_are_private_whatever_the_umask(tmp_path):
    previous = os.umask(0)  # the user's umask, inherited by the CLI: 000 gives 0777 and 0666
    try:
        _, run_dir = cli_run(tmp_path, "--no-monitor")
    finally:
        os.umask(previous)
    modes = {}
    for root, dirs, files in os.walk(run_dir):
        for name in dirs + files:
            path = os.path.join(root, name)
            modes[os.path.relpath(path, run_dir)] = stat.S_IMODE(os.lstat(path).st_mode)
    modes["."] = stat.S_IMODE(os.stat(run_dir).st_mode)
    assert {"summary.json", "trace.csv", "sas_service.log", "zenoh"} <= set(modes), sorted(modes)
    shared = {path: oct(mode) for path, mode in modes.items() if mode & 0o077}
    assert not shared, shared  # group and others: no access to anything of the run
    folders = [p for p in modes if os.path.isdir(os.path.join(run_dir, p))]
    assert all(modes[p] == 0o700 for p in folders), {p: oct(modes[p]) for p in folders}
