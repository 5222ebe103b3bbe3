"""``factory browse``: a dataset, and the runs trained on it, as a static HTML site (:mod:`factory.browse.site`)."""
