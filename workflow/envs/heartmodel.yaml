# Software environment of every rule (used with `--software-deployment-method conda`).
# The same pinned packages as requirements.txt; the heartmodel package itself is found
# through the PYTHONPATH the Snakefile sets.
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - -r ../../requirements.txt
