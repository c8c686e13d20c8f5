"""The patient's and therapist's live page, served locally and fed from zenoh (SSE)."""
