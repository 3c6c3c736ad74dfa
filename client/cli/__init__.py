"""The `actseg` command line: `main.py` dispatches to one module per subcommand in `commands/`; the options that
several commands share (reading files, model settings) and the terminal views live beside them."""
