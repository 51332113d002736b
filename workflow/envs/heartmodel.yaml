# Software environment of every rule (used with `--software-deployment-method conda`).
# The same pinned packages as requirements.txt, and the heartmodel package itself (editable:
# the rule scripts import it). pip runs beside the env file, here or in Snakemake's copy
# .snakemake/conda/<hash>.yaml: both lie two folders below the repository root.
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - -r ../../requirements.txt
      - -e ../..
