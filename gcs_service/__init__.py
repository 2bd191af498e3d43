"""gcs_service package."""
