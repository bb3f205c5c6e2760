"""What a user runs: the command line, the outputs it writes, the figures, the explorer
(in JupyterLab and served) and the teaching helpers of the notebooks."""
