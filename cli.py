from fitter.cli import run

run()
