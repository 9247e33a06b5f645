"""``bimodal explore --root DIR``: only the files under DIR, chosen on the page; the rest refused."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import urllib.error
import urllib.parse
import urllib.request
from importlib import resources
from pathlib import Path

import pytest

pytest.importorskip("bokeh")

from bimodal import default_latency_model, load_scenario, plan  # noqa: E402
from bimodal.errors import InputError  # noqa: E402
from bimodal.explorer.folder import MAX_NAME_CHARS, FolderApp, ServedFolder  # noqa: E402
from bimodal.explorer.server import ExplorerServer, free_port  # noqa: E402

SECRET = "do-not-serve-this-3f9a"


@pytest.fixture()
def tree(tmp_path):
    """root/ with a scenario, a plan in a sub-folder, links in and out; a secret scenario outside."""
    root = tmp_path / "root"
    (root / "plans").mkdir(parents=True)
    example = resources.files("bimodal") / "scenarios" / "example.toml"
    (root / "example.toml").write_text(example.read_text(encoding="utf-8"), encoding="utf-8")
    sc = load_scenario(str(root / "example.toml"))
    files = plan(sc, default_latency_model(), gamma=1.0, drones=False).write(root / "plans")
    for extra in ("edges", "nodes", "paths", "hubs", "limits"):  # the CSV tables are not offered
        assert not str(files.get(extra, ".csv")).endswith((".toml", ".json"))
    outside = tmp_path / "outside"
    outside.mkdir()
    secret = outside / "secret.toml"
    secret.write_text(example.read_text(encoding="utf-8").replace("title", f"# {SECRET}\ntitle", 1), encoding="utf-8")
    os.symlink(secret, root / "link_out.toml")                 # a link leading outside
    os.symlink(root / "example.toml", root / "link_in.toml")   # a link that stays inside
    os.symlink(outside, root / "dir_out")                      # a folder link leading outside
    (root / ".hidden.toml").write_text("x", encoding="utf-8")
    (root / "notes.txt").write_text("x", encoding="utf-8")
    return root, secret, files["json"]


def test_only_files_inside_the_folder_are_listed_and_resolved(tree):
    root, secret, plan_json = tree
    f = ServedFolder(root)
    rel_plan = Path(plan_json).relative_to(root).as_posix()
    assert f.files() == sorted(["example.toml", "link_in.toml", rel_plan])
    assert f.resolve("example.toml") == (root / "example.toml").resolve()
    assert f.resolve("link_in.toml") == (root / "example.toml").resolve()
    refused = {
        "../outside/secret.toml": "'..' in the name",
        "plans/../../outside/secret.toml": "'..' in the name",
        str(secret): "an absolute path",
        "~/secret.toml": "an absolute path",
        "link_out.toml": "leads outside the served folder",
        "dir_out/secret.toml": "leads outside the served folder",
        ".hidden.toml": "a hidden file",
        "notes.txt": "not a scenario (.toml) or plan (.json) file",
        "plans\\..\\..\\outside\\secret.toml": "a NUL or backslash",
        "example.toml\x00.json": "a NUL or backslash",
        "missing.toml": "no such file",
        "plans": "not a scenario",
        "": "no file named",
        "a" * (MAX_NAME_CHARS + 1) + ".toml": f"at most {MAX_NAME_CHARS}",
    }
    for name, why in refused.items():
        with pytest.raises(InputError, match=why.replace("(", r"\(").replace(")", r"\)")) as err:
            f.resolve(name)
        assert err.value.parameter == "file"
    with pytest.raises(InputError, match="not a folder"):
        ServedFolder(root / "example.toml")


def _get(url: str) -> tuple[int, str]:
    try:
        with urllib.request.urlopen(url, timeout=60) as r:
            return r.status, r.read().decode("utf-8", "replace")
    except urllib.error.HTTPError as err:
        return err.code, err.read().decode("utf-8", "replace")


def test_the_server_opens_files_inside_and_refuses_the_rest(tree):
    root, secret, plan_json = tree
    app = FolderApp(ServedFolder(root), curve=False)
    srv = ExplorerServer(app, port=free_port()).start_in_thread()
    try:
        # (the page's models come over the websocket; the HTML has the title)
        st, page = _get(srv.url + "?file=example.toml")
        assert st == 200 and "<title>bimodal explore: example</title>" in page
        assert list(app.apps) == ["example.toml"] and len(app.sessions) == 1
        rel_plan = Path(plan_json).relative_to(root).as_posix()
        st, page = _get(srv.url + "?file=" + urllib.parse.quote(rel_plan))
        assert st == 200 and "<title>bimodal explore: example</title>" in page
        assert app.apps[rel_plan].initial.gamma == 1.0 and app.apps[rel_plan].initial.drones is False
        for name, why in (("../outside/secret.toml", "'..' in the name"),
                          ("link_out.toml", "leads outside the served folder"),
                          ("dir_out/secret.toml", "leads outside the served folder"),
                          (str(secret), "an absolute path"),
                          ("%2e%2e/outside/secret.toml", "'..' in the name"),
                          ("..%2Foutside%2Fsecret.toml", "'..' in the name")):
            q = name if "%" in name else urllib.parse.quote(name)
            st, page = _get(srv.url + "?file=" + q)
            assert st == 200 and "<title>bimodal explore: refused</title>" in page, name
            assert SECRET not in page and why in app.refusals[-1], (name, app.refusals[-1])
        assert sorted(app.apps) == ["example.toml", rel_plan]           # nothing else was opened
        assert len(app.sessions) == 2                                   # no explorer page for a refusal
        st, page = _get(srv.url)                                        # no name: the first file
        assert st == 200 and "<title>bimodal explore: example</title>" in page
        st, _ = _get(srv.url + "download/" + "x" * 20 + "/plan.json")
        assert st == 404
    finally:
        srv.stop()


def test_the_cli_serves_a_folder_and_refuses_a_target_with_it(tree, tmp_path):
    root, _, _ = tree
    r = subprocess.run([sys.executable, "-m", "bimodal.cli", "explore", "sioux-falls", "--root", str(root)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        f"error: --root serves the files under {root}; drop TARGET 'sioux-falls' (choose it on the page)"]
    r = subprocess.run([sys.executable, "-m", "bimodal.cli", "explore", "--root", str(tmp_path / "none")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.strip() == f"error: --root is '{tmp_path / 'none'}', not a folder"
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "bimodal.cli", "explore", "--root", str(root), "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert f"3 files under {root.resolve()} at http://127.0.0.1:{port}/" in line
        st, page = _get(f"http://127.0.0.1:{port}/?file=link_out.toml")
        assert st == 200 and "<title>bimodal explore: refused</title>" in page and SECRET not in page
    finally:
        proc.terminate()
        proc.wait(20)
    shutil.rmtree(root)
