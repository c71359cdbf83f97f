"""The library names no domain: Taxi, trash and AGV plug in through the public Domain API."""

import io
import re
import tokenize
from pathlib import Path

LIBRARY = Path(__file__).resolve().parent.parent / "deepmaxq"
DOMAIN_WORDS = re.compile(r"taxi|trash|agv", re.IGNORECASE)


def code_tokens(path: Path):
    """(line, text) of every token of a module that is code: not a comment, not a string."""
    for tok in tokenize.generate_tokens(io.StringIO(path.read_text()).readline):
        if tok.type not in (tokenize.COMMENT, tokenize.STRING, getattr(tokenize, "FSTRING_MIDDLE", tokenize.STRING)):
            yield tok.start[0], tok.string


def test_no_module_of_the_library_names_a_domain_in_its_code():
    hits = [f"{p.relative_to(LIBRARY.parent)}:{line}: {text}"
            for p in sorted(LIBRARY.rglob("*.py")) for line, text in code_tokens(p) if DOMAIN_WORDS.search(text)]
    assert hits == []


def test_no_string_of_the_library_names_a_domain_outside_docstrings():
    """Strings that are code (messages, keys, paths) name no domain either; docstrings may name
    the built-in domains as examples."""
    hits = []
    for p in sorted(LIBRARY.rglob("*.py")):
        prev = None
        for tok in tokenize.generate_tokens(io.StringIO(p.read_text()).readline):
            if tok.type == tokenize.STRING and DOMAIN_WORDS.search(tok.string):
                docstring = prev is None or prev.type in (tokenize.INDENT, tokenize.NEWLINE, tokenize.DEDENT)
                if not docstring:
                    hits.append(f"{p.relative_to(LIBRARY.parent)}:{tok.start[0]}: {tok.string[:60]}")
            if tok.type not in (tokenize.NL, tokenize.COMMENT):
                prev = tok
    assert hits == []
