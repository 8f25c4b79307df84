"""Shipped sequence files (package data)."""
