"""gqcnn's tensor dataset layout: the layout itself (`layout`), export to it (`export`), import from it
(`importer`)."""
