"""Thin argparse front ends of the ``pmpc-offboard`` subcommands (each calls a library function)."""
