"""The README's promises: its two commands, and a settings table in step with service.config.Settings."""

import re
from pathlib import Path

from service.config import Settings

README = (Path(__file__).resolve().parent.parent / "README.md").read_text()
CI = (Path(__file__).resolve().parent.parent / ".ci" / "run").read_text()


def test_ci_runs_the_readme_test_command():
    blocks = re.findall(r"```bash\n(.*?)\n```", README, re.S)
    run, test = blocks[0].strip(), blocks[1].strip()
    assert "fusion-planner serve" in run and "pip install -e ." in run
    assert "pytest" in test
    assert test in CI


def test_every_setting_is_in_the_table_with_its_default():
    table = README.split("### Settings", 1)[1].split("\n## ", 1)[0]
    rows = dict(re.findall(r"^\| `(FUSION_[A-Z_0-9]+)` \| ([^|]+) \|", table, re.M))
    fields = Settings.model_fields
    assert set(rows) == {f"FUSION_{name.upper()}" for name in fields}
    for name, info in fields.items():
        shown = rows[f"FUSION_{name.upper()}"].strip()
        if info.default_factory is not None:
            continue  # e.g. the CPU count
        default = info.default
        want = "unset" if default is None else f"`{str(default).lower() if isinstance(default, bool) else default}`"
        assert shown == want, (name, shown, want)
