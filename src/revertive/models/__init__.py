"""revertive.models"""
