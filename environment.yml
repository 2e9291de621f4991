# conda route (thin wrapper): python + pip, then exactly the pinned pip requirements.
# CI exercises the pip route (`make test` builds .venv from requirements.txt); tests/test_environment.py
# checks that this file and requirements.txt agree.
name: ifmatch
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - -r requirements.txt
      - -e .
