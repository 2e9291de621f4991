"""``python -m ifmatch.bench {preprocess,train,infer}``: the benches live in :mod:`ifmatch.studies.bench`."""

from .studies.bench import main

if __name__ == "__main__":
    raise SystemExit(main())
