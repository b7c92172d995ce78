"""agrihil.drivers"""
