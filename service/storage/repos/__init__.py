"""Repositories: all the SQL of Calwatch, one module per aggregate."""
