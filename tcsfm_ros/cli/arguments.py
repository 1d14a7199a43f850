"""Argument types and options shared by the ``tcsfm`` subcommands.

A setting of the typed config (:mod:`tcsfm_ros.core.config`) has one name on the command
line: its key, given as ``--set SECTION.FIELD=VALUE`` (:func:`add_overrides_option`). The
flags that named some of them before (``tcsfm eval --window``, ``tcsfm export --backend``)
are deprecated aliases (:func:`add_deprecated_flag`), turned into that ``--set`` item as they
are parsed.
"""

import argparse
import json
import sys


def positive_int(text: str) -> int:
    """Parse a positive integer argument (argparse ``type=``)."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f'must be a positive integer, got {text}')
    return value


def size_torch_pools(overrides) -> None:
    """Size torch's thread pools once, at the command's start, where ``--set`` names them.

    ``overrides``: the command's parsed ``--set`` (``{'inference.threads': 2, ...}``). A
    non-zero ``inference.threads`` (and ``inference.inter_op_threads``) sizes torch's
    intra-op and inter-op pools and OpenCV's (:func:`~tcsfm_ros.core.threads.apply_torch_threads`),
    as ``vo_node`` does from its parameters; absent or 0, torch's own choice stands. A tracker
    never changes them. Raises ``ConfigError`` for a value ``inference`` refuses.
    """
    threads = overrides.get('inference.threads', 0)
    if not threads:
        return
    from tcsfm_ros.core.config import InferenceConfig
    from tcsfm_ros.core.threads import apply_torch_threads, ThreadSettings
    inference = InferenceConfig(threads=threads, inter_op_threads=overrides.get(
        'inference.inter_op_threads', InferenceConfig.inter_op_threads))
    apply_torch_threads(ThreadSettings.resolve(inference.threads, inference.inter_op_threads))


# --- one name per setting: --set, and the deprecated flags that stand for one of its keys ------

#: Where the parsed ``--set`` items are kept (``args.set``: ``['egomotion.window=centred']``).
OVERRIDES_DEST = 'set'
#: Where the deprecated flags given so far are kept: ``{config key: flag}``.
FLAGS_DEST = 'deprecated_flags'


def override_key(item: str) -> str:
    """Return the dotted key of one ``--set`` item (``'scale.mode'`` of ``'scale.mode=fixed'``)."""
    return item.partition('=')[0].strip()


def _same_value(first: str, second: str) -> bool:
    """Say whether two ``--set`` items of one key give it the same value (parsed as YAML)."""
    from tcsfm_ros.core.overrides import ConfigError, parse_overrides
    try:
        return parse_overrides([first]) == parse_overrides([second])
    except ConfigError:
        return first.strip() == second.strip()


def _add_override(parser, namespace, item: str, flag) -> None:
    """Add one ``--set`` item to ``namespace`` (``flag``: the deprecated flag it came from).

    A key given both by a deprecated flag and by ``--set`` is refused (``parser.error``, exit
    status 2) when the two values differ; when they agree (as in result files written before
    the flag was deprecated, whose recorded commands name both) it is kept once. A flag given
    twice: the last one wins, as it did when the flag was an option of its own.
    """
    items = list(getattr(namespace, OVERRIDES_DEST, None) or [])
    flags = dict(getattr(namespace, FLAGS_DEST, None) or {})
    key = override_key(item)
    earlier = [i for i in items if override_key(i) == key]
    if earlier and (flag is None) != (flags.get(key) is None):  # a flag and --set: one key
        if not _same_value(earlier[-1], item):
            parser.error(f'{flag or flags[key]} and --set {key} name the same setting: give '
                         f'only --set {key}=VALUE')
        return
    if flag is not None:
        items = [i for i in items if override_key(i) != key]
        flags[key] = flag
    setattr(namespace, OVERRIDES_DEST, items + [item])
    setattr(namespace, FLAGS_DEST, flags)


class OverridesAction(argparse.Action):
    """``--set SECTION.FIELD=VALUE ...``: the items of every ``--set`` given, in order.

    Checked against the deprecated flags that name one of the same keys
    (:class:`DeprecatedFlagAction`), whichever comes first.
    """

    def __call__(self, parser, namespace, values, option_string=None):
        """Add ``values`` (the items after one ``--set``) to ``namespace.set``."""
        for item in values:
            _add_override(parser, namespace, item, None)


def format_override_value(value) -> str:
    """Return ``value`` as the text of a ``--set`` item that reads back as ``value`` (YAML).

    ``4`` -> ``4``; ``'centred'`` -> ``centred``; a string YAML would read as something
    else (``''``, ``'null'``, ``'1.5'``) is double-quoted: ``""``.
    """
    import yaml

    from tcsfm_ros.core.overrides import read_yaml
    text = str(value)
    if isinstance(value, str):
        try:
            same = read_yaml(text) == value
        except yaml.YAMLError:
            same = False
        if not same:
            return json.dumps(value)
    return text


class DeprecatedFlagAction(argparse.Action):
    """A deprecated flag that is another name of one config key: translated into ``--set``.

    ``--window centred`` becomes the item ``egomotion.window=centred`` of ``args.set`` as it
    is parsed (the command sees one setting, whichever name was used) and prints one line to
    stderr naming the key to use. Hidden from ``--help``.
    """

    def __init__(self, option_strings, dest, key=None, **kwargs):
        """Register the flag (``key``: the dotted config key it stands for)."""
        if not key:
            raise ValueError('a deprecated flag needs the config key it stands for')
        self.key = key
        kwargs.setdefault('help', argparse.SUPPRESS)
        kwargs.setdefault('default', argparse.SUPPRESS)
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        """Print the deprecation line and add ``KEY=VALUE`` to ``namespace.set``."""
        item = f'{self.key}={format_override_value(values)}'
        print(f'{parser.prog}: {option_string} is deprecated: use --set {item}',
              file=sys.stderr)
        _add_override(parser, namespace, item, option_string)


def add_overrides_option(parser: argparse.ArgumentParser, help_text: str) -> None:
    """Add ``--set SECTION.FIELD=VALUE ...`` (repeatable; ``args.set``, a list) to ``parser``."""
    parser.add_argument('--set', dest=OVERRIDES_DEST, nargs='+', default=[],
                        action=OverridesAction, metavar='SECTION.FIELD=VALUE', help=help_text)


def add_deprecated_flag(parser: argparse.ArgumentParser, flag: str, key: str,
                        **kwargs) -> None:
    """Add ``flag``, a deprecated name of the config key ``key``, to ``parser``.

    ``kwargs``: what the flag accepted (``type=``, ``choices=``), so that what it refused
    before is refused as before. The parser must have :func:`add_overrides_option`.
    """
    parser.add_argument(flag, dest='deprecated_' + flag.lstrip('-').replace('-', '_'),
                        action=DeprecatedFlagAction, key=key, **kwargs)
