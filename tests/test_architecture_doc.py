"""docs/architecture.md names only modules, folders and attributes that exist."""

import importlib
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "mamba_rl"
DOC = ROOT / "docs" / "architecture.md"


def named_paths(text: str) -> set[str]:
    """Every `...py` file and `.../` folder written in backticks, relative to src/mamba_rl/."""
    names = set(re.findall(r"`([\w/]+\.py)`", text)) | set(re.findall(r"`([\w/]+/)`", text))
    return names | set(re.findall(r"\b((?:\w+/)*\w+\.py)\b", text))


def named_attributes(text: str) -> set[tuple[str, str]]:
    """Every `module.ATTRIBUTE` such as `config.PRESETS` or `config.PRESET_ENV_DEFAULTS`."""
    return set(re.findall(r"`(config)\.([A-Z_]+)`", text))


def test_every_module_and_folder_the_architecture_page_names_exists():
    text = DOC.read_text()
    paths = named_paths(text)
    assert {"runs/loop.py", "dreamer/world_model.py", "envs/registry.py", "baselines/"} <= paths  # the parser works
    # tests/... is relative to the repository; a bare env.py / spec.py / ... is a family folder's (PRN's here)
    missing = sorted(path for path in paths if not (PACKAGE / path).exists() and not (ROOT / path).exists()
                     and not ("/" not in path and (PACKAGE / "envs" / "families" / "prn" / path).exists()))
    assert not missing, f"docs/architecture.md names modules that do not exist: {missing}"


def test_every_attribute_and_function_the_architecture_page_names_exists():
    text = DOC.read_text()
    for module, attribute in named_attributes(text):
        assert hasattr(importlib.import_module(f"mamba_rl.{module}"), attribute), f"{module}.{attribute}"
    for function in ("register_functional", "register_gymnasium_only", "make_vector"):
        assert f"`{function}`" not in text or hasattr(importlib.import_module("mamba_rl.envs.registry"), function)
    assert hasattr(importlib.import_module("mamba_rl.dreamer.world_model"), "world_model_loss")
    assert hasattr(importlib.import_module("mamba_rl.dreamer.actor_critic"), "imagine")


def test_every_module_of_the_package_is_on_the_page():
    """Every module outside baselines/, report/ and the family folders, and every family folder."""
    text = DOC.read_text()
    paths = named_paths(text)
    families = PACKAGE / "envs" / "families"
    modules = [path.relative_to(PACKAGE).as_posix() for path in PACKAGE.rglob("*.py")
               if path.name != "__init__.py" and path.parent.name not in ("baselines", "report")
               and families not in path.parents]
    modules += [folder.relative_to(PACKAGE).as_posix() + "/" for folder in families.iterdir()
                if (folder / "spec.py").exists()]
    absent = sorted(module for module in modules if module not in paths)
    assert not absent, f"modules and family folders missing from docs/architecture.md's map: {absent}"
