"""Generated from proto/ by umi_core.protogen; do not edit."""
