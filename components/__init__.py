
__all__ = ["registered"]


def registered() -> dict:
    """:data:`hycosim.automaton.native.REGISTRY` with every accelerated kernel of the
    project: the blocks' modules register theirs when imported, so this imports them."""
    import hycosim.automaton.family  # noqa: F401
    import hycosim.automaton.master  # noqa: F401
    from hycosim.automaton.native import REGISTRY

    from .control import blocks  # noqa: F401
    from .formation import consensus  # noqa: F401
    from .quadrotor import attitude, mixer, plant, position  # noqa: F401

    return dict(REGISTRY)
