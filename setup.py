"""What pyproject.toml cannot declare: the clone's top-level ``assets/`` ships inside the package.

``assets/`` stays where the generator and the docs put it; a wheel (``pip install .``) carries it as
``decap_diff/assets/``, which ``decap_diff.paths.ASSET_ROOT`` finds in an installed copy. ``verify/`` (the Drake
report) ships as its own top-level package, as a clone imports it. Everything else is in pyproject.toml.
"""

from setuptools import find_packages, setup

setup(
    packages=[*find_packages(include=["decap_diff", "decap_diff.*", "verify", "verify.*"]), "decap_diff.assets"],
    package_dir={"decap_diff.assets": "assets"},
)
