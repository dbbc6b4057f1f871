"""sparsenav.models"""
