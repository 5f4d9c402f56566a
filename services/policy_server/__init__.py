"""umi_policy: manipulation policies that publish ``ee/trajectory`` (replay today; the diffusion server: issue 6)."""
