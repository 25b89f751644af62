"""Plumbing (layer 2): the exception tree, the one module that reads the clock, strict YAML
reading, the config schemas and the default configs that ship with the package."""
