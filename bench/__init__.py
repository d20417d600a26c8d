"""The maintained benchmarks, one module each, run from the repository root as ``python -m bench.<name>``.

``bench/README.md`` lists them with their command, what they measure, their runtime and their result files
(``bench/results/<name>.md``, with ``.json`` / ``.png`` beside it where useful).
"""
