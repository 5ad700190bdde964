"""Viewers of a gait library: the Rerun recording of the whole grid (``rerun_log``, the one
module that imports rerun) and matplotlib figures for reports (``figures``), both drawn from
the gaits over two steps (``motion``)."""


def __getattr__(name):
    if name in ("write_recording", "spawn_viewer"):  # lazily: rerun loads on first use
        from hzdjax.viz import rerun_log

        return getattr(rerun_log, name)
    if name in ("write_figures", "gait_figures"):
        from hzdjax.viz import figures

        return getattr(figures, name)
    raise AttributeError(f"module 'hzdjax.viz' has no attribute {name!r}")


__all__ = ["gait_figures", "spawn_viewer", "write_figures", "write_recording"]
