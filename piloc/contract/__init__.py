"""The plugin contract: what a plugin implements and what piloc checks.

* :mod:`piloc.contract.hookspecs`: every hook a plugin can implement.
* :mod:`piloc.contract.api`: what the hooks return (registrations, comm strategies, reward
  terms, fallback planners) and what their objects must do.
* :mod:`piloc.contract.manager`: loading plugins through the ``piloc`` entry points, looking
  up and building what they register, reporting broken ones.
* :mod:`piloc.contract.checks`: the checks of every output a plugin's object returns.
"""
