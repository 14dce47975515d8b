"""atvsnet.pipelines: what the ``atvsnet`` commands do, as plain functions a Python user calls.

One call per ``atvsnet`` command, its option fields as keywords: ``train.train``,
``inference.run_evaluate`` / ``run_predict`` / ``run_adapt``, ``predictions.fuse_folder``,
``demo.run_demo``, ``reconstruct.reconstruct`` (with ``sfm``: structure from motion, and
``predictions``: the per-view prediction folders and their fusion), ``sample.write_sample``,
``blend.blend_checkpoints``. The building blocks: ``evaluate``, ``predict``, ``adapt``; and what
they share: ``options`` (every setting, its default and its check,
declared once), ``checkpoint`` and ``rundir`` (files and run folders), ``trainlog``, ``data``,
``distributed``, ``precision``, ``threads``. Built on ``atvsnet.nn`` and mvsgeom; never imports
``atvsnet.cli``.
"""
