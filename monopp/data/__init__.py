"""Datasets: readers of KITTI, Cityscapes and image folders, and the synthetic world.

``build_dataset`` / ``build_loader`` (``monopp.data.loader``) build any of them from a
``DataConfig``; they are imported on first use, so importing this package stays cheap.
"""

__all__ = ["build_dataset", "build_loader"]


def __getattr__(name: str):
    if name in __all__:
        from monopp.data import loader

        return getattr(loader, name)
    raise AttributeError(f"module 'monopp.data' has no attribute {name!r}")
