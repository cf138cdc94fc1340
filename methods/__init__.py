"""The built-in methods; importing this package registers them."""

from methods import external, official, threepnet, waffleandrange, waffleiron  # noqa: F401
