"""umi_policy: manipulation policies that publish ``ee/trajectory`` (the replay policy; the UMI diffusion policy's
model, whose server is issue 6)."""
