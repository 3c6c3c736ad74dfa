"""The three top-level folders service/, client/ and protocol/ install as actseg.service, actseg.client and
actseg.protocol (the layout our users asked for). pyproject.toml cannot express "every subpackage of a
remapped folder", so this file lists them; everything else lives in pyproject.toml."""
from setuptools import find_packages, setup

ROOTS = ("service", "client", "protocol")
packages, package_dir = [], {}
for root in ROOTS:
    package_dir[f"actseg.{root}"] = root
    packages.append(f"actseg.{root}")
    packages += [f"actseg.{root}.{sub}" for sub in find_packages(root)]

setup(packages=packages, package_dir=package_dir, package_data={"actseg.protocol": ["vectors/*", "*.md"], "actseg.client.demo": ["data/*.npz", "data/*.md"]},
      include_package_data=True)
