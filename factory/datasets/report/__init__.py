"""The report of a dataset: plots, gallery and card from its statistics (:mod:`factory.datasets.statistics`), and the
writing of them."""
