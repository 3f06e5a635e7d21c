"""``python -m mhr_cli.sample [-o DIR]``: regenerate the embedded default model."""
import argparse

from mhr_cli.sample.generate import main

parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("-o", "--output", default="sample_assets", help="output folder (default: sample_assets)")
main(parser.parse_args().output)
