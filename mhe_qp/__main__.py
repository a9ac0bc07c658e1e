"""``python -m mhe_qp`` runs the CLI."""

from mhe_qp.cli import main

main()
