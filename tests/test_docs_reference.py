"""The reference pages cannot drift from the code: every config key is in the rendered
configuration reference, the CLI page documents the click group the console script runs,
and the service page installs hapticd where the unit runs it from."""

from __future__ import annotations

import dataclasses
import importlib.util
import re

from docs_examples import ROOT

from hapticd.schema import section_keys


def _hook():
    spec = importlib.util.spec_from_file_location(
        "config_reference", ROOT / "docs" / "hooks" / "config_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _chapters(markdown: str, level: str) -> dict[str, str]:
    """Heading text -> the Markdown under it, for headings of exactly this level."""
    parts = re.split(rf"^{level} (.+)$", markdown, flags=re.MULTILINE)
    return {parts[i].strip(): parts[i + 1] for i in range(1, len(parts), 2)}


def test_every_config_key_is_in_the_reference():
    hook = _hook()
    text = hook.render()
    chapters = _chapters(text, "##")
    for name, cls in hook.sections():
        assert f"`{name}:`" in chapters, name
        if name == "driver":
            drivers = _chapters(chapters[f"`{name}:`"], "###")
            for kind, driver in hook.drivers():
                heading = next(h for h in drivers if h.startswith(f"`kind: {kind}`"))
                for key in section_keys(driver.Params):
                    assert f"| `{key}` |" in drivers[heading], f"driver {kind}: {key}"
            continue
        if name == "scene":  # a list: each kind of object's keys under its heading
            kinds = _chapters(chapters[f"`{name}:`"], "###")
            for kind, params in hook.scene_kinds():
                heading = next(h for h in kinds if h.startswith(f"`kind: {kind}`"))
                for key in section_keys(params):
                    assert f"| `{key}` |" in kinds[heading], f"scene {kind}: {key}"
            continue
        for key in section_keys(cls):
            assert f"| `{key}` |" in chapters[f"`{name}:`"], f"{name}.{key}"


def test_a_new_key_is_documented_by_existing():
    """The table is made from the dataclass, whatever it holds."""
    from hapticd.control.params import spec

    @dataclasses.dataclass(frozen=True)
    class Section:
        brand_new: float = spec(2.5, unit="N", gt=0.0, le=10.0, doc="a key added today")

    row = _hook().table(Section).splitlines()[-1]
    assert row == "| `brand_new` | `2.5` | N | number: > 0, ≤ 10 | a key added today |"


def test_the_page_uses_the_hook():
    page = (ROOT / "docs" / "reference" / "configuration.md").read_text(encoding="utf-8")
    config = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    assert _hook().MARKER in page
    assert "docs/hooks/config_reference.py" in config


def test_the_cli_page_documents_the_console_script():
    page = (ROOT / "docs" / "reference" / "cli.md").read_text(encoding="utf-8")
    pyproject = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    assert 'hapticd = "hapticd.cli.main:main"' in pyproject
    assert ":module: hapticd.cli.main" in page and ":command: main" in page


def test_the_service_page_matches_the_unit():
    unit = (ROOT / "systemd" / "hapticd@.service").read_text(encoding="utf-8")
    page = (ROOT / "docs" / "hardware" / "service.md").read_text(encoding="utf-8")
    exec_start = re.search(r"^ExecStart=(\S+)", unit, re.MULTILINE)[1]
    venv = exec_start.removesuffix("/bin/hapticd")
    assert f"ExecStart={exec_start} serve /etc/hapticd/%i.yaml" in page
    assert f"python3 -m venv {venv}" in page and f"{venv}/bin/pip install ." in page


def test_the_readme_links_to_files_that_exist():
    """The README is not part of the site, so `mkdocs build --strict` does not check it."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    targets = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", readme)
    local = [t for t in targets if "://" not in t]
    assert local and all((ROOT / t).exists() for t in local), \
        [t for t in local if not (ROOT / t).exists()]
