"""revertive.introspection"""
