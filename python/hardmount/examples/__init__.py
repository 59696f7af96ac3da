"""Shipped examples (python/hardmount/examples/any_plant.py)."""
