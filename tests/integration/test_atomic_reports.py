"""compare and experiments write atomically (issue 14): their folder appears only when complete, an existing one is
refused unless --overwrite replaces it whole, and a crash in the middle leaves nothing behind."""

import pytest

import twisttilt.app.experiments as ex
from twisttilt.app.cli import main
from twisttilt.errors import InputError

SHORT = 'schema = 1\nname = "short"\ndescription = "test"\nduration_s = 1.0\n[[setpoints]]\nt_s = 0.5\nz_m = 0.1\n'


@pytest.fixture
def scen(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text(SHORT)
    return path


def test_compare_refuses_a_used_folder_before_flying_and_overwrite_replaces_it(tmp_path, scen, monkeypatch):
    out = tmp_path / "cmp"
    out.mkdir()
    (out / "old.txt").write_text("another run\n")
    flown = []
    real = ex._fly_one
    monkeypatch.setattr(ex, "_fly_one", lambda *a, **k: flown.append(1) or real(*a, **k))
    with pytest.raises(InputError, match="already holds files"):
        ex.run_compare(scenario=scen, out=out)
    assert flown == [] and (out / "old.txt").exists()
    c = ex.run_compare(scenario=scen, out=out, overwrite=True)
    assert not (out / "old.txt").exists() and c.html_path == out / "report.html" and c.html_path.exists()
    assert all(p.is_dir() and out in p.parents for ps in c.run_dirs.values() for p in ps)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temporary folder left


def test_a_crash_in_the_middle_of_compare_or_experiments_leaves_no_folder(tmp_path, scen, monkeypatch, capsys):
    calls = []

    def crash(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("injected crash in the second run")
        return real(*args, **kwargs)

    real = ex._fly_one
    monkeypatch.setattr(ex, "_fly_one", crash)
    assert main(["compare", "--scenario", str(scen), "--fidelity", "design", "--seeds", "1",
                 "--out", str(tmp_path / "cmp")]) == 3
    assert "internal error" in capsys.readouterr().err
    assert not (tmp_path / "cmp").exists()
    calls.clear()
    with pytest.raises(RuntimeError):
        ex.run_experiments(out=tmp_path / "exp", scenarios=[scen, scen], progress=False)
    assert not (tmp_path / "exp").exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_experiments_returns_the_paths_of_its_finished_folder(tmp_path, scen):
    e = ex.run_experiments(out=tmp_path / "exp", scenarios=[scen], progress=False)
    assert e.index_html == tmp_path / "exp" / "index.html" and e.index_html.exists()
    (r,) = e.reports.values()
    assert r.html_path.exists() and (tmp_path / "exp") in r.html_path.parents
