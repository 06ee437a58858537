"""Robot driver tests; the shared contracts get pytest's assertion messages."""

import pytest

pytest.register_assert_rewrite(f"{__name__}.contract")
