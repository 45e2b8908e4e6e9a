"""Command-line options derived from a codec's ``__init__`` signature: one option per parameter,
its type and default the signature's, its choices the class's ``choices``, its help the line of
the class docstring that names it, so the command line never repeats (nor forgets) a codec's
parameters."""
from __future__ import annotations

import inspect
import re

# Shorter names the command line has always had, beside the canonical --n-clusters etc.
ALIASES = {"n_clusters": "--clusters", "n_exemplars": "--exemplars", "train_sparsity": "--sparsity",
           "random_state": "--seed"}


def parameters(cls) -> list[inspect.Parameter]:
    return [p for p in inspect.signature(cls.__init__).parameters.values() if p.name != "self"]


def _docs(cls) -> dict:
    """{parameter: description} from the docstring's "name[, name]   description" lines, each with
    the lines indented under it (a description is whole, not its first line)."""
    out, current, indent = {}, None, None
    for line in (cls.__doc__ or "").splitlines():
        m = re.match(r"(\s{2,})(\w+(?:, \w+)*)(\s{2,})(\S.*)", line)
        if m:
            current = m.group(2).split(", ")
            indent = len(m.group(1)) + len(m.group(2)) + len(m.group(3))
            for name in current:
                out[name] = m.group(4).strip()
        elif current and line.strip() and len(line) - len(line.lstrip()) >= indent:
            for name in current:
                out[name] += " " + line.strip()
        else:
            current = None
    return out


def _boolean(text):
    t = str(text).lower()
    if t in ("1", "true", "yes", "on"):
        return True
    if t in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"expected true or false, got {text!r}")


def add_codec_options(parser, cls, title=None) -> None:
    """An option group of ``cls``'s parameters (dest: the parameter's name)."""
    docs = _docs(cls)
    g = parser.add_argument_group(title or f"{cls.__name__} options (defaults: the codec's own)")
    for p in parameters(cls):
        flags = [ALIASES[p.name]] if p.name in ALIASES else []
        flags.append("--" + p.name.replace("_", "-"))
        kind = type(p.default) if p.default is not inspect.Parameter.empty and p.default is not None else str
        boolean = kind is bool
        kind = _boolean if boolean else kind     # bool("false") is True
        kind = getattr(cls, "option_types", {}).get(p.name, kind)
        how = "; true or false" if boolean else ""
        g.add_argument(*flags, dest=p.name, type=kind, default=p.default, choices=cls.choices.get(p.name),
                       metavar="{true,false}" if boolean else None,
                       help=f"{docs.get(p.name, p.name)} (default {p.default!r}{how})".replace("%", "%%"))


def codec_from_args(cls, args):
    """``cls`` built from the parsed options (the codec checks their values itself)."""
    return cls(**{p.name: getattr(args, p.name) for p in parameters(cls)})
