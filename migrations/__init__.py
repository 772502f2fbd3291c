"""The alembic scripts of the store's schema (env.py, versions/), installed as `varstudy.migrations`.

The folder sits at the top of the repository; pyproject.toml maps the package `varstudy.migrations`
onto it (`[tool.setuptools.package-dir]`), so a wheel carries it at varstudy/migrations/ and an
editable install resolves the import here. varstudy/store/migrate.py finds it either way.
"""
