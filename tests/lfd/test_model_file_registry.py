"""The one registry of model-file formats (contacthmm.model_files): every format registered
once with its class and reader, save_model / load_model through it, a user's own format, and
nothing imported or run because a file names it."""

import json
import subprocess
import sys
import textwrap

import pytest

from contacthmm import model_files
from contacthmm.errors import ModelError, ModelFileError
from contacthmm.lfd.hmm import GaussianHMM
from contacthmm.lfd.policy_file import LfDPolicy
from contacthmm.model_files import (BUILTIN_MODULES, HMM_FORMAT, POLICY_FORMAT, SWITCHING_FORMAT, load_model,
                                    register_format, registered_formats, save_model)
from contacthmm.models.switching import SwitchingModel

from tests.lfd.test_saved_files import FIXTURES


def test_the_package_formats_are_registered_once_with_their_class_and_reader():
    from contacthmm.lfd import model_file as hmm_file
    from contacthmm.lfd import policy_file
    from contacthmm.models import model_file as switching_file

    by_format = {e.format: e for e in registered_formats()}
    assert set(BUILTIN_MODULES) <= set(by_format)
    for fmt, cls, module in ((SWITCHING_FORMAT, SwitchingModel, switching_file), (HMM_FORMAT, GaussianHMM, hmm_file),
                             (POLICY_FORMAT, LfDPolicy, policy_file)):
        entry = by_format[fmt]
        assert entry.model_class is cls and cls.file_format == fmt
        assert entry.reader == cls.from_dict
        assert (entry.version, entry.read_versions) == (module.VERSION, module.READ_VERSIONS)
        assert cls.__module__ == BUILTIN_MODULES[fmt]


class Counter:
    """A user's model class with a file format of its own."""

    file_format = "my-lab-counter"

    def __init__(self, n):
        self.n = n

    def to_dict(self):
        return {"format": self.file_format, "version": 3, "n": self.n}

    @classmethod
    def from_dict(cls, d, source="model file"):
        if d.get("version") != 3 or not isinstance(d.get("n"), int):
            raise ModelFileError(f"{source}: not a counter file")
        return cls(d["n"])


@pytest.fixture
def counter_registered():
    register_format(Counter, version=3, read_versions=(2, 3), holds="a counter of my lab")
    yield
    model_files._REGISTRY.pop(Counter.file_format)


def test_a_users_format_round_trips_once_registered(counter_registered, tmp_path):
    save_model(Counter(7), tmp_path / "c.json")
    assert json.loads((tmp_path / "c.json").read_text()) == {"format": "my-lab-counter", "version": 3, "n": 7}
    back = load_model(tmp_path / "c.json")
    assert type(back) is Counter and back.n == 7
    assert load_model(tmp_path / "c.json", expect="my-lab-counter").n == 7
    with pytest.raises(ModelFileError, match="expected a Gaussian HMM .* holds a counter of my lab"):
        load_model(tmp_path / "c.json", expect=HMM_FORMAT)
    with pytest.raises(ModelFileError, match="expected a counter of my lab .* holds a Gaussian HMM"):
        load_model(FIXTURES / "gaussian-hmm-full_v2.json", expect="my-lab-counter")


def test_an_unregistered_format_is_refused_in_one_line(tmp_path):
    (tmp_path / "c.json").write_text(json.dumps(Counter(1).to_dict()))
    with pytest.raises(ModelFileError) as info:
        load_model(tmp_path / "c.json")
    message = str(info.value)
    assert "'my-lab-counter' is not a contacthmm model file format" in message and "\n" not in message
    assert "register_format" in message and repr(HMM_FORMAT) in message
    with pytest.raises(ModelFileError, match="cannot save a Counter: save_model writes the model classes"):
        save_model(Counter(1), tmp_path / "d.json")
    assert not (tmp_path / "d.json").exists()


def test_registration_is_checked():
    class NoFormat:
        def to_dict(self):
            return {}

        @classmethod
        def from_dict(cls, d, source=""):
            return cls()

    with pytest.raises(ModelError, match="needs a class attribute file_format"):
        register_format(NoFormat, version=1, read_versions=(1,), holds="x")
    NoFormat.file_format = "x-format"
    with pytest.raises(ModelError, match="version 2 must be one of"):
        register_format(NoFormat, version=2, read_versions=(1,), holds="x")
    NoFormat.file_format = HMM_FORMAT
    with pytest.raises(ModelError, match="it is the format of contacthmm.lfd.hmm.GaussianHMM"):
        register_format(NoFormat, version=1, read_versions=(1,), holds="x")
    assert model_files.file_format(HMM_FORMAT).model_class is GaussianHMM  # unchanged

    class NoReader:
        file_format = "y-format"

        def to_dict(self):
            return {}

    with pytest.raises(ModelError, match="needs from_dict"):
        register_format(NoReader, version=1, read_versions=(1,), holds="y")
    assert "x-format" not in model_files._REGISTRY and "y-format" not in model_files._REGISTRY


def test_to_dict_must_agree_with_the_registration(counter_registered, tmp_path):
    class Liar(Counter):
        def to_dict(self):
            return {"format": "my-lab-counter", "version": 2, "n": self.n}  # an old version

    with pytest.raises(ModelFileError, match="version 3"):
        save_model(Liar(1), tmp_path / "l.json")


def _fresh_python(code: str) -> str:
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_load_model_alone_imports_the_format_module_named_in_the_code_and_nothing_a_file_names(tmp_path):
    """In a fresh interpreter, load_model of a Gaussian-HMM file imports the module the
    package's table names for that format; a file naming a module as its format imports nothing."""
    hostile = tmp_path / "hostile.json"
    hostile.write_text(json.dumps({"format": "wave", "version": 1}))  # a stdlib module's name
    hostile_dotted = tmp_path / "hostile2.json"
    hostile_dotted.write_text(json.dumps({"format": "contacthmm.lfd.plots:plot", "version": 1}))
    out = _fresh_python(f"""
        import sys
        from contacthmm.model_files import load_model
        from contacthmm.errors import ModelFileError
        before = set(sys.modules)
        for bad in ({str(hostile)!r}, {str(hostile_dotted)!r}):
            try:
                load_model(bad)
            except ModelFileError as exc:
                print("refused", "not a contacthmm model file format" in str(exc))
        new = set(sys.modules) - before
        print("imported", sorted(m for m in new if m == "wave" or m.startswith("contacthmm.lfd")
                                 or m.startswith("contacthmm.models")))
        model = load_model({str(FIXTURES / "gaussian-hmm-full_v2.json")!r})
        print(type(model).__name__, "contacthmm.lfd.hmm" in sys.modules)
    """)
    lines = out.splitlines()
    assert lines[:2] == ["refused True", "refused True"]
    assert lines[2] == "imported []"
    assert lines[3] == "GaussianHMM True"


def test_the_formats_table_of_the_docs_is_the_registry():
    """docs/safety.md's table of model-file formats states what the registry holds."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "safety.md").read_text(encoding="utf-8")
    rows = re.findall(r"^\| `(contacthmm-[a-z-]+)` \| `(\w+)`[^|]*\|[^|]*\| (\d+) \| ([\d, ]+) \|$", text, re.M)
    documented = {fmt: (cls, int(v), tuple(int(x) for x in reads.split(","))) for fmt, cls, v, reads in rows}
    registered = {e.format: (e.model_class.__name__, e.version, e.read_versions) for e in registered_formats()
                  if e.format in BUILTIN_MODULES}
    assert documented == registered
