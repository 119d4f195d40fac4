"""The residual task assembled: variant names, and the task env over a prior."""

import pytest

from tasks.residual_insertion import Variant


def test_variant_names_parse_to_kind_reward_and_modality():
  assert Variant.parse("prior") == Variant("prior", "task", "T")
  assert Variant.parse("prior_TA").modality == "T+A"
  assert Variant.parse("residual_expert_A") == Variant("residual", "expert", "A")
  assert Variant.parse("residual_hybrid") == Variant("residual", "hybrid", "T")
  assert [Variant.parse(n).prior_name for n in ("residual_task", "residual_hybrid_A",
                                                "residual_hybrid_TA", "ppo")] == [
      "prior", "prior_A", "prior_TA", "prior"]
  assert Variant.parse("residual_hybrid_TA").needs_audio and not Variant.parse("ppo").needs_audio
  for bad in ("prior_T", "prior_B", "prior_A_TA", "ppo_A", "residual_hybrid_X", "residual_fancy"):
    with pytest.raises(ValueError, match="unknown variant"):
      Variant.parse(bad)
