"""The ``radar-bias`` subcommands, one module each, exposing ``add_parser(subparsers)``.

May import: everything (commands are the top layer).
"""
