"""Tracking stage: skeleton, soft-object body, PCA motion models and the deterministic tracker."""
