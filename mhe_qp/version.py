"""The package version, as a public name other packages import.

``VERSION`` is the one place the version is written inside the package (``pyproject.toml``
carries the same string for the build); ``mhe_qp.__version__`` is the same object for tools
that look for the dunder, while code inside the project imports
``from mhe_qp.version import VERSION``.
"""

__all__ = ["VERSION"]

#: The release of mhe-qp (PEP 440), written into generated packages and reports.
VERSION: str = "0.1.0"
