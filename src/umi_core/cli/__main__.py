"""`python -m umi_core.cli ...` = `umi ...` (what torchrun starts per rank: umi_wbc.train.dist)."""

from umi_core.cli import main

main()
