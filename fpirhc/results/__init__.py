"""The results layer: loading runs from the store, summaries, the paper's claims, figures and tables.

:mod:`~fpirhc.results.load`, :mod:`~fpirhc.results.summary`, :mod:`~fpirhc.results.claims`,
:mod:`~fpirhc.results.figures`, :mod:`~fpirhc.results.paper_tables` and :mod:`~fpirhc.results.paper`;
:mod:`~fpirhc.results.analysis` gathers their public names (``fpirhc.analysis`` re-exports it). This layer
reads :mod:`fpirhc.runs` and :mod:`fpirhc.method`; neither imports it.
"""
