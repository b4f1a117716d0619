import os

from hypothesis import HealthCheck, settings

# CI gets more examples than a developer's edit-test loop; both are deterministic
# per example database, and neither is allowed to be slow.
settings.register_profile("ci", max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", max_examples=60, deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")
