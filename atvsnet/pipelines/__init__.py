"""atvsnet.pipelines: what the ``atvsnet`` commands do, as plain functions a Python user calls.

``train``, ``evaluate``, ``predict``, ``adapt``, ``reconstruct`` (with ``sfm``: structure from
motion, and ``predictions``: the per-view prediction folders and their fusion), ``demo``,
``sample``, ``blend``; and what they share: ``options`` (every setting, its default and its check,
declared once), ``checkpoint`` and ``rundir`` (files and run folders), ``trainlog``, ``data``,
``distributed``, ``precision``, ``threads``. Built on ``atvsnet.nn`` and mvsgeom; never imports
``atvsnet.cli``.
"""
